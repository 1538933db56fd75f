"""A scene of two parts where a different low-level planner is clearly better in each, for
the switch's learning test, and a neural planner that always walks straight on.

Room A (x in [0, 2], z in [0, 4]) has a beam across its whole width at 0.90-0.97 m, just
above the 0.88 m tall agent: the body walks under it (the NavGrid's obstacle band ends at
the agent's height), but the classical planner's Egomap counts everything up to 10 cm
above the camera (`EgomapConfig.obstacle_max` None: camera height + 0.1 m), so to π^c the
beam is a wall that closes the room, and it turns on the spot. Episodes there face a goal
2 m straight ahead, beyond the beam: walking straight on is the best plan.

Room B (x in [2.1, 5], z in [0, 4], walled off from A) is empty; its episodes have the goal
about 1 m *behind* the agent: walking straight on leads away from it (and into a wall),
while π^c turns round and walks to it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from hybridnav.geometry import yaw_to_quat
from hybridnav.planners.neural import ActorCritic, save_weights
from hybridnav.planners.neural.policy import PolicyConfig
from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.agent import Action
from hybridnav.sim.episodes import Episode, write_dataset

SCENE = "regions.glb"
BEAM_Y = (0.90, 0.97)  # above the agent (0.88 m), below the classical map's band top (0.98 m)
ROOM_A_X, ROOM_B_X = (0.0, 2.0), (2.1, 5.0)
A_GOAL_Z = 0.3  # by room A's wall (z = 0): walking on past the goal is blocked, not away


def write_region_task(root: Path, per_part: int = 8, seed: int = 0) -> tuple[Path, Path]:
    """(dataset path, scenes root): `per_part` episodes in each room, ids "A<i>" / "B<i>"."""
    root.mkdir(parents=True, exist_ok=True)
    b = box_room((ROOM_B_X[1], 4.0))
    b.add_box((ROOM_A_X[1], 0.0, 0.0), (ROOM_B_X[0], 2.5, 4.0), SemanticClass.WALL)
    b.add_box((ROOM_A_X[0], BEAM_Y[0], 1.2), (ROOM_A_X[1], BEAM_Y[1], 1.4), SemanticClass.WALL,
              color=(120, 90, 60))  # fmt: skip
    scene = b.build(SceneMeta("regions"))
    save_scene(scene, root / SCENE)
    grid = build_navgrid(scene)
    rng = np.random.default_rng(seed)

    def episode(eid: str, start: np.ndarray, yaw: float, goal: np.ndarray) -> Episode:
        return Episode(eid, SCENE, tuple(start), tuple(yaw_to_quat(yaw)), tuple(goal),
                       grid.geodesic_distance(start, goal), 0.2)  # fmt: skip

    episodes = []
    for i in range(per_part):  # A: facing -z (yaw 0), the goal 2-2.25 m ahead beyond the beam
        x = 0.5 + 1.0 * i / max(per_part - 1, 1)
        start = np.array([x, 0.0, A_GOAL_Z + 2.0 + 0.25 * (i % 2)])
        episodes.append(episode(f"A{i}", start, 0.0, np.array([x, 0.0, A_GOAL_Z])))
    while len(episodes) < 2 * per_part:  # B: the goal about 1 m behind, within ±30°
        start = np.array([rng.uniform(2.7, 4.4), 0.0, rng.uniform(0.6, 3.4)])
        yaw = rng.uniform(-math.pi, math.pi)
        back = yaw + math.pi + rng.uniform(-math.pi / 6, math.pi / 6)
        goal = start + rng.uniform(1.0, 1.25) * np.array([-math.sin(back), 0.0, -math.cos(back)])
        if not (ROOM_B_X[0] + 0.5 < goal[0] < ROOM_B_X[1] - 0.4 and 0.4 < goal[2] < 3.6):
            continue
        episodes.append(episode(f"B{len(episodes) - per_part}", start, yaw, goal))
    return write_dataset(episodes, root / "regions.json.gz"), root


def write_forward_weights(path: Path, config: PolicyConfig, seed: int = 0) -> Path:
    """A real ActorCritic whose actor head is set by hand to always propose MOVE_FORWARD:
    last layer's weights zero, its bias +20 for MOVE_FORWARD (sampled, another action has
    probability ~6e-9). Its visual encoder keeps its seeded random initialisation, which the
    switch's encoder starts from."""
    torch.manual_seed(seed)
    model = ActorCritic(config, (120, 160))
    last = model.actor[-1] if isinstance(model.actor, torch.nn.Sequential) else model.actor
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[int(Action.MOVE_FORWARD)] = 20.0
    return save_weights(model, path, camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                        env={"max_depth": 10.0})  # fmt: skip
