"""``env.sort_debris``: the learner's state vector with its debris slots ordered by distance to
the goal, farthest first (a TorchRL transform, applied before the frame stack).

The simulator lists debris in a fixed order, so an MLP policy must learn "fetch the debris still
out of the goal" once for every slot it can be in. Measured on 3 debris with the env's dense
reward (``examples/sac/README.md``): the policies of the unsorted state sweep one (gripper) or
two (medium stick) debris in the first ~20 steps and then leave the rest for the remaining ~80.
Sorted, the debris still to fetch is always in the first slots.

The state layout (``virl_envs::EnvSpec``): ``[robot x, y, debris_i x, y (i < n), cos, sin,
|robot - debris_i| / 2.828 (n), |debris_i y - 1| / 2.828 (n), (gripper: finger opening),
(same-shape: is_target_i (n))]``. Each debris' four per-debris values move together; the sort
key is ``|debris_i y - 1|``, descending, ties kept in the simulator's order. Bounds are the same
for every slot, so the observation spec does not change.
"""

from __future__ import annotations

import torch
from torchrl.envs.transforms import ObservationTransform


def debris_columns(num_debris: int, state_dim: int) -> torch.Tensor:
    """``[n, k]`` column indices of each debris' values in the state vector: x, y, distance to
    the robot, distance to the goal and, for the same-shape variant (its n target flags are
    last), its target flag. What follows the debris values (nothing, the finger opening, the
    flags or both) is told apart by its length; with one debris there is nothing to sort."""
    n = num_debris
    rest = state_dim - (4 + 4 * n)
    if n < 1 or rest not in (0, 1, n, n + 1):
        raise ValueError(f"a state vector of {state_dim} values does not fit {n} debris")
    cols = [[2 + 2 * i, 3 + 2 * i, 4 + 2 * n + i, 4 + 3 * n + i] for i in range(n)]
    if n > 1 and rest >= n:
        for i in range(n):
            cols[i].append(state_dim - n + i)
    return torch.tensor(cols, dtype=torch.long)


def sort_debris(obs: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """``obs [..., D]`` with the debris slots of ``cols [n, k]`` ordered by distance to the goal
    (column 3 of ``cols``), farthest first; every other value unchanged."""
    goal_dist = obs[..., cols[:, 3]]  # [..., n]
    order = torch.sort(goal_dist, dim=-1, descending=True, stable=True).indices  # [..., n]
    src = cols[order]  # [..., n, k]: the columns each sorted slot reads
    dst = cols.expand(src.shape).flatten(-2)
    return obs.clone().scatter_(-1, dst, torch.gather(obs, -1, src.flatten(-2)))


class SortDebris(ObservationTransform):
    """Orders the debris slots of ``observation`` by distance to the goal, farthest first."""

    def __init__(self, num_debris: int, state_dim: int, in_keys: list[str] | None = None) -> None:
        keys = in_keys or ["observation"]
        super().__init__(in_keys=keys, out_keys=list(keys))
        self.register_buffer("cols", debris_columns(num_debris, state_dim))

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return sort_debris(obs, self.cols)

    def _reset(self, tensordict, tensordict_reset):  # type: ignore[no-untyped-def]
        return self._call(tensordict_reset)


__all__ = ["SortDebris", "debris_columns", "sort_debris"]
