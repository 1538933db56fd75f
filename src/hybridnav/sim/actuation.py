"""LoCoBot actuation noise: what a real base does when told "forward 0.25 m" or "turn 10°".

The model is PyRobot's, as habitat-sim ships it (``PyRobotNoisyActuationSpec``), so agents
evaluated here under noise face the same corruption as in Habitat and in the hybrid-planner
paper. Every action is a translation in the agent's frame followed by a rotation about +y:

* a forward step of `amount` metres really moves ``amount + n_along`` along the heading and
  ``n_across`` to the agent's right, then turns by ``n_yaw`` radians (+ left), with
  (n_along, n_across) from the controller's *linear-motion* translation model and n_yaw from
  its *linear-motion* rotation model;
* a turn of `angle` radians really turns by ``angle + sign(angle) * n_yaw`` (so left and right
  both overshoot on average) after translating by (n_along, n_across), all drawn from the
  *rotational-motion* models.

Each component is an independent Gaussian truncated to ±3σ (PyRobot's "always truncate to 3
standard deviations"). Additionally the commanded direction is never reversed: n_along of a
forward step is truncated below at -0.95·amount and n_yaw of a turn at -0.95·|angle|, as
habitat-sim does. Noise is sampled at multiplier 1 and then scaled by `multiplier`, so 0 gives
exactly the noiseless motion. Sampling is by inverse CDF from one uniform draw per component:
deterministic given the generator.

The tables give each component's mean and its variance (the diagonal of a covariance, as
habitat-sim's ``_TruncatedMultivariateGaussian`` reads them: σ = sqrt(variance)); metres for
translation, radians for rotation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

__all__ = [
    "ACTUATION_NOISE_NAMES",
    "LOCOBOT_NOISE",
    "ActuationNoise",
    "ControllerNoise",
    "Motion",
    "MotionNoise",
    "TruncatedGaussian",
    "actuation_noise",
    "format_multiplier",
]

TRUNCATION_SIGMAS = 3.0  # PyRobot truncates every component at ±3σ
MIN_FRACTION = 0.05  # a commanded motion is never undone: noise >= -(1 - 0.05) * amount

_STD_NORMAL = NormalDist()


@dataclass(frozen=True)
class TruncatedGaussian:
    """Independent Gaussian components truncated to mean ± 3σ, given means and variances."""

    mean: tuple[float, ...]
    variance: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.mean) != len(self.variance) or not self.mean:
            raise ValueError(
                f"TruncatedGaussian needs as many variances as means, got mean={self.mean}, "
                f"variance={self.variance}"
            )
        if not all(math.isfinite(v) and v >= 0 for v in self.variance):
            raise ValueError(
                f"TruncatedGaussian.variance must be finite and >= 0, got {self.variance}"
            )

    @property
    def std(self) -> tuple[float, ...]:
        return tuple(math.sqrt(v) for v in self.variance)

    def bounds(self, lower: Sequence[float | None] | None = None) -> list[tuple[float, float]]:
        """Truncation interval (in σ units) per component: ±3σ, its lower end raised to the
        absolute value `lower[i]` where one is given."""
        out = []
        for i, (mean, std) in enumerate(zip(self.mean, self.std, strict=True)):
            a, b = -TRUNCATION_SIGMAS, TRUNCATION_SIGMAS
            lo = None if lower is None else lower[i]
            if lo is not None and std > 0:
                a = min(max(a, (lo - mean) / std), b)
            out.append((a, b))
        return out

    def sample(
        self, u: Sequence[float], lower: Sequence[float | None] | None = None
    ) -> list[float]:
        """Map uniforms u in [0, 1) (one per component) to truncated-Gaussian samples by the
        inverse CDF (scalar maths: a step draws only three numbers, and numpy's per-call
        overhead would cost more than the maths)."""
        out = []
        for (a, b), ui, mean, std in zip(self.bounds(lower), u, self.mean, self.std, strict=True):
            if std == 0.0 or b - a < 1e-12:
                out.append(mean + std * a)
                continue
            pa, pb = _STD_NORMAL.cdf(a), _STD_NORMAL.cdf(b)
            p = min(max(pa + float(ui) * (pb - pa), 1e-300), 1.0 - 1e-16)
            z = min(max(_STD_NORMAL.inv_cdf(p), a), b)  # clamp the last-ulp rounding
            out.append(mean + std * z)
        return out


@dataclass(frozen=True)
class MotionNoise:
    """Noise of one kind of motion: translation (along, across) in metres, rotation in rad."""

    translation: TruncatedGaussian
    rotation: TruncatedGaussian


@dataclass(frozen=True)
class ControllerNoise:
    """A base controller's noise for forward steps (`linear`) and turns (`rotational`)."""

    linear: MotionNoise
    rotational: MotionNoise


def _model(tm: list[float], tv: list[float], rm: float, rv: float) -> MotionNoise:
    return MotionNoise(TruncatedGaussian(tuple(tm), tuple(tv)), TruncatedGaussian((rm,), (rv,)))


# LoCoBot noise, measured by PyRobot (https://pyrobot.org) and published with habitat-sim in
# facebookresearch/habitat-sim, src_python/habitat_sim/agent/controls/pyrobot_noisy_controls.py
# (`pyrobot_noise_models["LoCoBot"]`): per controller, for linear and rotational motion,
# the translation noise means [along, across] and variances, then the rotation noise mean and
# variance. "proportional" is the controller the project uses by default.
LOCOBOT_NOISE: dict[str, ControllerNoise] = {
    "proportional": ControllerNoise(
        linear=_model([0.017, 0.042], [0.007, 0.023], 0.031, 0.026),
        rotational=_model([0.001, 0.005], [0.001, 0.004], 0.043, 0.017),
    ),
    "ilqr": ControllerNoise(
        linear=_model([0.014, 0.009], [0.006, 0.005], 0.008, 0.004),
        rotational=_model([0.003, 0.003], [0.002, 0.003], 0.023, 0.012),
    ),
    "movebase": ControllerNoise(
        linear=_model([0.074, 0.036], [0.019, 0.033], 0.189, 0.038),
        rotational=_model([0.002, 0.003], [0.0, 0.002], 0.219, 0.019),
    ),
}


@dataclass(frozen=True)
class Motion:
    """A motion in the agent's frame: `forward` metres along the heading, `right` metres to
    its right, then a turn of `yaw` radians (+ left)."""

    forward: float
    right: float
    yaw: float


@dataclass(frozen=True)
class ActuationNoise:
    """PyRobot's LoCoBot actuation noise for one controller, scaled by `multiplier`."""

    controller: str = "proportional"
    multiplier: float = 1.0

    def __post_init__(self) -> None:
        if self.controller not in LOCOBOT_NOISE:
            raise ValueError(
                f"ActuationNoise.controller {self.controller!r} is not known; choose one of "
                f"{sorted(LOCOBOT_NOISE)}"
            )
        m = self.multiplier
        if not (
            isinstance(m, int | float | np.integer | np.floating)
            and not isinstance(m, bool)
            and math.isfinite(m)
            and m >= 0
        ):
            raise ValueError(f"ActuationNoise.multiplier must be a finite number >= 0, got {m!r}")

    @property
    def model(self) -> ControllerNoise:
        return LOCOBOT_NOISE[self.controller]

    def forward(self, amount: float, rng: np.random.Generator) -> Motion:
        """The motion really made when `amount` metres forward are commanded."""
        m = self.model.linear
        u = rng.random(3).tolist()
        t = m.translation.sample(u[:2], [-(1.0 - MIN_FRACTION) * abs(amount), None])
        r = m.rotation.sample(u[2:])
        k = self.multiplier
        sign = 1.0 if amount >= 0 else -1.0  # a backward step overshoots backwards
        return Motion(amount + sign * k * t[0], sign * k * t[1], k * r[0])

    def turn(self, angle: float, rng: np.random.Generator) -> Motion:
        """The motion really made when a turn of `angle` radians (+ left) is commanded."""
        m = self.model.rotational
        u = rng.random(3).tolist()
        t = m.translation.sample(u[:2])
        r = m.rotation.sample(u[2:], [-(1.0 - MIN_FRACTION) * abs(angle)])
        k = self.multiplier
        sign = 1.0 if angle >= 0 else -1.0  # left and right turns both overshoot
        return Motion(k * t[0], k * t[1], angle + sign * k * r[0])


ACTUATION_NOISE_NAMES = ("none", "locobot", "locobot-ilqr", "locobot-movebase")


def format_multiplier(multiplier: float) -> str:
    """The shortest text that reads back as exactly `multiplier` ("0.5", not "0.500000"):
    run labels, header lines and reproduce commands must not round two settings into one."""
    short = f"{multiplier:g}"
    return short if float(short) == multiplier else repr(float(multiplier))


def actuation_noise(name: str, multiplier: float = 1.0) -> ActuationNoise | None:
    """Noise model by name: "none" (None), "locobot" (proportional controller, the default of
    the paper's noisy tests), "locobot-ilqr", "locobot-movebase"."""
    key = str(name).strip().lower()
    if key == "none":
        return None
    controller = {
        "locobot": "proportional",
        "locobot-ilqr": "ilqr",
        "locobot-movebase": "movebase",
    }.get(key)
    if controller is None:
        raise ValueError(
            f"unknown actuation noise {name!r}; choose one of {list(ACTUATION_NOISE_NAMES)}"
        )
    return ActuationNoise(controller=controller, multiplier=multiplier)
