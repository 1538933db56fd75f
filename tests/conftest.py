"""Shared test settings."""

from __future__ import annotations

import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    # two test processes on two cores: a second intra-op thread in each would oversubscribe
    # the machine, and the tiny networks' steps slow down many times over
    torch.set_num_threads(1)
