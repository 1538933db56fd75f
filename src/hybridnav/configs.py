"""One rule for every config section: a mapping's keys must be the dataclass's fields.

A typo in a config file (``lrr: 1e-4``) must be an error naming the key and the keys that
exist, never a silently ignored setting; every section (env, policy, ppo, imitation, the
run itself) checks the same way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

__all__ = ["check_keys"]


def check_keys(cls: Any, d: Mapping[str, Any], section: str) -> dict[str, Any]:
    """`d` as a dict, after checking that every key is a field of dataclass `cls`."""
    known = {f.name for f in fields(cls)}
    extra = sorted(set(d) - known)
    if extra:
        raise ValueError(f"unknown {section} config keys {extra}; known keys: {sorted(known)}")
    return dict(d)
