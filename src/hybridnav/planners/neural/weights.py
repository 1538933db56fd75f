"""The neural planner's weights file: the network's config, the camera it was trained with
and its parameters, loadable without the trainer.

A weights file (``.pt``) is a plain dict that ``torch.load(weights_only=True)`` reads:
``format``, ``version``, ``policy`` (PolicyConfig as a dict), ``num_actions`` (4 for a
planner, 2 for a switch), ``camera`` (width, height,
hfov_deg the network was trained with), ``env`` (the depth range and sensors it saw),
``state_dict`` and ``meta`` (free-form: command, steps, ...). Parameters may be stored as
float16 to ship small; they are loaded back as float32.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from hybridnav.planners.neural.policy import ActorCritic, PolicyConfig
from hybridnav.shipped import shipped_path
from hybridnav.sim.render import CameraSpec

__all__ = [
    "WeightsError",
    "file_sha256",
    "load_weights",
    "paired_neural_sha256",
    "save_weights",
    "WeightsInfo",
    "trained_camera",
    "weights_info",
]

FORMAT = "hybridnav-neural"
VERSION = 1


class WeightsError(ValueError):
    """A weights file that is missing, corrupt or not a hybridnav neural planner's."""


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes: how a switch names the π^n it was trained beside, and what
    an evaluation's config.json records beside each weights path."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def paired_neural_sha256(switch_path: str | Path, info: Mapping[str, Any]) -> str | None:
    """The SHA-256 of the π^n file a switch was trained beside: its metadata's
    ``neural_sha256`` (written by `hybridnav train hybrid`), else the ``neural_sha256`` of the
    manifest beside the file (``<name>.json``, for switches shipped before the metadata had
    it), else None (unknown)."""
    sha = (info.get("meta") or {}).get("neural_sha256")
    if sha:
        return str(sha)
    manifest = Path(switch_path).with_suffix(".json")
    try:
        sha = json.loads(manifest.read_text()).get("neural_sha256")
    except (OSError, ValueError, AttributeError):
        return None
    return str(sha) if sha else None


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """torch.save to a temporary file beside `path`, fsync, then rename: a kill never
    leaves a half-written file under the real name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_weights(
    model: ActorCritic,
    path: str | Path,
    *,
    camera: Mapping[str, Any],
    env: Mapping[str, Any],
    meta: Mapping[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write `model` as a weights file (float16 parameters if `half`)."""
    state = {
        k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
        for k, v in model.state_dict().items()
    }
    obj = {
        "format": FORMAT,
        "version": VERSION,
        "policy": model.config.to_dict(),
        "num_actions": model.num_actions,
        "camera": dict(camera),
        "env": dict(env),
        "state_dict": state,
        "meta": dict(meta or {}),
    }
    return atomic_torch_save(obj, path)


def load_weights(path: str | Path, device: str | torch.device = "cpu") -> tuple[ActorCritic, dict]:
    """(model in eval mode, the file's dict without the state_dict) from a weights file or a
    training checkpoint (which holds the same keys); a shipped name such as
    ``weights/neural_world2.pt`` is found from any folder."""
    path = shipped_path(path)
    if not path.is_file():
        raise WeightsError(f"weights file {path} not found; train one with `hybridnav train "
                           "neural` or use the shipped weights/neural_world2.pt")
    try:
        obj = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a bad file
        raise WeightsError(f"weights file {path} could not be read ({exc}); is it a "
                           "hybridnav weights file, fully written?") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise WeightsError(f"{path} is not a hybridnav neural planner weights file")
    if int(obj.get("version", -1)) > VERSION:
        raise WeightsError(f"{path} has format version {obj.get('version')}; this hybridnav "
                           f"reads up to {VERSION}: upgrade hybridnav")
    try:
        config = PolicyConfig.from_dict(obj["policy"])
        cam = obj["camera"]
        model = ActorCritic(config, (int(cam["height"]), int(cam["width"])),
                            num_actions=int(obj.get("num_actions", 4)))  # fmt: skip
        state = {k: v.float() if v.is_floating_point() else v for k, v in obj["state_dict"].items()}
        model.load_state_dict(state)
    except (KeyError, ValueError, RuntimeError, TypeError) as exc:
        raise WeightsError(f"weights file {path} does not match this hybridnav's network "
                           f"({exc})") from None
    model.to(device).eval()
    info = {k: v for k, v in obj.items() if k != "state_dict"}
    return model, info


@dataclass(frozen=True)
class WeightsInfo:
    """What a weights file says about itself, read in one place: the trainer, the robot
    agent, the manifest and the CLI all ask it which camera the file was trained with,
    what kind of network it is and how it was trained.

    `camera` is the trained camera: the training config's (a preset, or a robot's own as a
    mapping, mount height included), else the image size and field of view the file
    records; `preset` names the training config's camera preset (for files that record
    none, the preset whose image and field of view they have; None for a camera of its
    own), which is what a command evaluates it with by default."""

    path: Path
    num_actions: int
    policy: dict[str, Any]
    camera: CameraSpec
    preset: str | None
    env: dict[str, Any]
    meta: dict[str, Any]

    @property
    def kind(self) -> str:
        """"switch" (π^h: 2 outputs, classical or neural) or "neural" (π^n: the actions)."""
        return "switch" if self.num_actions == 2 else "neural"

    @classmethod
    def from_info(cls, info: Mapping[str, Any], path: str | Path) -> WeightsInfo:
        """From `load_weights`' already loaded `info` (`path` names the file in errors)."""
        cam = info.get("camera") or {}
        env = dict(info.get("env") or {})
        env_cam = env.get("camera")
        try:
            if isinstance(env_cam, str) and env_cam in CameraSpec.preset_names():
                spec = CameraSpec.preset(env_cam)
            elif isinstance(env_cam, dict):
                spec = CameraSpec(**{k: v for k, v in env_cam.items()
                                     if k in CameraSpec.__dataclass_fields__})  # fmt: skip
            else:
                spec = CameraSpec(width=int(cam["width"]), height=int(cam["height"]),
                                  hfov_deg=float(cam["hfov_deg"]))  # fmt: skip
        except (KeyError, TypeError, ValueError) as e:
            raise WeightsError(f"weights {path} do not record their camera ({e}); re-export "
                               "them with `hybridnav weights export`") from None
        if cam and (int(cam["width"]), int(cam["height"])) != (spec.width, spec.height):
            raise WeightsError(f"weights {path} record two cameras ({cam} and {env_cam}); "
                               "retrain or re-export them")  # fmt: skip
        return cls(path=Path(path), num_actions=int(info.get("num_actions", 4)),
                   policy=dict(info.get("policy") or {}), camera=spec,
                   preset=_preset_of(env_cam, cam), env=env, meta=dict(info.get("meta") or {}))


def _preset_of(env_cam: Any, cam: Mapping[str, Any]) -> str | None:
    """The training config's camera preset; where it records none, the preset whose image
    size and field of view (within 0.5°) the recorded camera has."""
    if isinstance(env_cam, str) and env_cam in CameraSpec.preset_names():
        return env_cam
    if env_cam is not None:  # a camera of its own
        return None
    for name in CameraSpec.preset_names():
        spec = CameraSpec.preset(name)
        if (int(cam.get("width", -1)), int(cam.get("height", -1))) == (spec.width, spec.height) \
                and abs(float(cam.get("hfov_deg", -1.0)) - spec.hfov_deg) <= 0.5:  # fmt: skip
            return name
    return None


def weights_info(path: str | Path) -> WeightsInfo:
    """The `WeightsInfo` of the weights file (or training checkpoint) at `path`."""
    path = shipped_path(path)
    _, info = load_weights(path)
    return WeightsInfo.from_info(info, path)


def trained_camera(path: str | Path) -> str | None:
    """The name of the camera preset the weights at `path` were trained with, so that a
    command evaluates them with it by default (the planner refuses another field of view);
    None where the file records a camera that is no preset."""
    return weights_info(path).preset
