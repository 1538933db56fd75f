"""Files the package ships: the trained weights with their manifests, and the configs.

Commands and docs name them as the checkout lays them out (``weights/neural_world2.pt``,
``configs/neural_cpu.yaml``), so that one spelling works everywhere: in the checkout, from
any other folder of an editable install, and from a wheel, which carries them as package
data under ``hybridnav/_shipped`` (setup.py copies them there; candidates stay out of it).
A file of that name in the current folder always wins, so a user's own copy is never
shadowed by the packaged one.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["SHIPPED_FOLDERS", "config_path", "config_presets", "shipped_path"]

# the checkout's folders whose top-level files a wheel carries (setup.py's PATTERNS)
SHIPPED_FOLDERS = ("weights", "configs")
_CHECKOUT = Path(__file__).resolve().parents[2]


def _packaged(rel: Path) -> Path | None:
    """The wheel's copy of `rel`, or the editable checkout's, if either exists."""
    try:
        packaged = Path(str(resources.files("hybridnav").joinpath("_shipped", *rel.parts)))
    except (ModuleNotFoundError, TypeError):  # not importable as files (a zip): no copy
        packaged = None
    if packaged is not None and packaged.is_file():
        return packaged
    checkout = _CHECKOUT / rel
    if (_CHECKOUT / "pyproject.toml").is_file() and checkout.is_file():
        return checkout
    return None


def shipped_path(path: str | Path) -> Path:
    """`path` as given when it exists or does not name a shipped file; else the shipped
    copy of ``weights/...`` or ``configs/...`` (so the defaults work from any folder)."""
    p = Path(path)
    if p.exists() or p.is_absolute() or p.parts[:1] not in {(f,) for f in SHIPPED_FOLDERS}:
        return p
    return _packaged(p) or p


def config_path(name: str | Path) -> Path:
    """A training config by path, or by the bare name of a shipped preset: ``neural_cpu``,
    ``neural_cpu.yaml`` and ``configs/neural_cpu.yaml`` are one file."""
    p = Path(name)
    if p.is_file():
        return p
    if len(p.parts) == 1:
        p = Path("configs") / (p.name if p.suffix in (".yaml", ".yml") else f"{p.name}.yaml")
    return shipped_path(p)


def config_presets() -> list[str]:
    """The names of the shipped training configs (the wheel's, or the checkout's)."""
    for folder in (Path(str(resources.files("hybridnav").joinpath("_shipped", "configs"))),
                   _CHECKOUT / "configs"):  # fmt: skip
        names = sorted(f.stem for f in folder.glob("*.yaml"))
        if names:
            return names
    return []
