"""Shared test settings.

The scene and task builders the tests share (`rl_scenes`, `apartment_task`, `region_scenes`)
are plain modules beside the tests: pytest puts this folder on sys.path (its default
``prepend`` import mode, no __init__.py here), so tests import them by name."""

from __future__ import annotations

import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    # two test processes on two cores: a second intra-op thread in each would oversubscribe
    # the machine, and the tiny networks' steps slow down many times over
    torch.set_num_threads(1)
