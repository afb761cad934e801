"""The dual-branch action space of the AOD task (paper Sec. IV-A): the one place it is defined.

An action is (type, range): type in {north, south, east, west, up, down, stop}, range in 1..A
(A = 4 by default; one unit is one grid step, 40 m horizontally / 30 m vertically). The Q-network
scores both branches and sums them; Gymnasium sees a flat ``Discrete(7 * A)`` with
``flat = type * A + (range - 1)``. A stop's range is ignored by the environment (it moves nothing
and costs nothing).
"""

from __future__ import annotations

from enum import IntEnum


class ActionType(IntEnum):
    NORTH = 0
    SOUTH = 1
    EAST = 2
    WEST = 3
    UP = 4
    DOWN = 5
    STOP = 6


NUM_TYPES = len(ActionType)
DEFAULT_MAX_RANGE = 4
ACTION_NAMES: tuple[str, ...] = tuple(t.name.lower() for t in ActionType)

# Grid displacement (di east, dj north, dk up) of one unit of each type.
UNIT_DELTA: dict[ActionType, tuple[int, int, int]] = {
    ActionType.NORTH: (0, 1, 0),
    ActionType.SOUTH: (0, -1, 0),
    ActionType.EAST: (1, 0, 0),
    ActionType.WEST: (-1, 0, 0),
    ActionType.UP: (0, 0, 1),
    ActionType.DOWN: (0, 0, -1),
    ActionType.STOP: (0, 0, 0),
}


def num_actions(max_range: int = DEFAULT_MAX_RANGE) -> int:
    return NUM_TYPES * max_range


def action_type(name: str | int) -> ActionType:
    """ActionType from a name ('north') or value; ValueError names the bad value."""
    if isinstance(name, str):
        try:
            return ActionType[name.strip().upper()]
        except KeyError:
            raise ValueError(
                f'unknown action type {name!r}; known: {", ".join(ACTION_NAMES)}'
            ) from None
    try:
        return ActionType(int(name))
    except ValueError:
        raise ValueError(f'action type {name!r} out of range 0..{NUM_TYPES - 1}') from None


def stop_mask(max_range: int = DEFAULT_MAX_RANGE) -> list[bool]:
    """Per flat action, whether it is a stop (every range of STOP; the range is ignored)."""
    return [flat // max_range == int(ActionType.STOP) for flat in range(num_actions(max_range))]


def check_range(rng: int, max_range: int = DEFAULT_MAX_RANGE) -> int:
    if not 1 <= int(rng) <= max_range:
        raise ValueError(f'action range {rng!r} out of 1..{max_range}')
    return int(rng)


def to_flat(kind: ActionType | str | int, rng: int, max_range: int = DEFAULT_MAX_RANGE) -> int:
    return int(action_type(kind)) * max_range + check_range(rng, max_range) - 1


def from_flat(flat: int, max_range: int = DEFAULT_MAX_RANGE) -> tuple[ActionType, int]:
    if not 0 <= int(flat) < num_actions(max_range):
        raise ValueError(f'flat action {flat!r} out of 0..{num_actions(max_range) - 1}')
    return ActionType(int(flat) // max_range), int(flat) % max_range + 1


def displacement(kind: ActionType | str | int, rng: int) -> tuple[int, int, int]:
    """Grid-cell displacement of (type, range); zero for stop."""
    di, dj, dk = UNIT_DELTA[action_type(kind)]
    return di * rng, dj * rng, dk * rng


def move_distance(kind: ActionType | str | int, rng: int) -> int:
    """Movement distance in grid units, the paper's metric (sum of ranges of the moves)."""
    return 0 if action_type(kind) is ActionType.STOP else int(rng)
