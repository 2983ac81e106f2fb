"""
The plant's state vector: named blocks, in the order the integrators need (no ROS; numpy).

One state vector holds every state of the plant. Each effect declares the blocks it needs
(:class:`StateBlock`); the layout orders them by kind, so that each kind is one contiguous
slice:

========== ============================================ =====================================
kind       what its rate is                             examples
========== ============================================ =====================================
VELOCITY   generalized force [N*m or N] times the       ``wheel_speeds`` omega_w [rad/s]
           inverse inertia of the base dynamics
COORDINATE a rate given directly                        ``wheel_angles`` theta [rad]
INTEGRAL   a rate given directly; no rate depends on    ``electrical_energy`` [J]
           it (a running integral, e.g. energy)
========== ============================================ =====================================

The dynamic states (VELOCITY and COORDINATE) are integrated with their linear part and the
nonlinear remainder; INTEGRAL states are quadratures along that solution (see
``docs/plant_numerics.md``).
"""

import enum
from typing import Dict, Iterable, NamedTuple, Tuple

import numpy as np


class StateKind(enum.IntEnum):
    """What a block's rate is (the order of the kinds is their order in the layout)."""

    VELOCITY = 0
    COORDINATE = 1
    INTEGRAL = 2


class StateBlock(NamedTuple):
    """
    A named block of the state vector.

    Attributes
    ----------
    name : str
        The block's name, unique in a layout (e.g. ``'wheel_speeds'``).
    size : int
        Its number of states (> 0).
    kind : StateKind
        What its rate is (see the module).
    unit : str
        The unit of its states (documentation).

    """

    name: str
    size: int
    kind: StateKind
    unit: str = ''


class StateLayout:
    """
    Named slices of one state vector, shape (size,): velocity, coordinate, integral blocks.

    Blocks of the same kind keep the order in which they were given. A block given twice
    (two effects that both need ``wheel_speeds``) is one block; its size and kind must agree.

    Parameters
    ----------
    blocks : iterable of StateBlock
        The blocks, in any order of kinds.

    Raises
    ------
    ValueError
        If a size is not a positive integer, or one name is given with two sizes or kinds.

    """

    def __init__(self, blocks: Iterable[StateBlock]):
        """Order the blocks by kind and assign each its slice (see the class)."""
        unique: Dict[str, StateBlock] = {}
        for block in blocks:
            block = StateBlock(block.name, block.size, StateKind(block.kind), block.unit)
            if not isinstance(block.size, int) or block.size <= 0:
                raise ValueError(f'state block {block.name!r} must have a size > 0, got '
                                 f'{block.size!r}')
            known = unique.get(block.name)
            if known is None:
                unique[block.name] = block
            elif (known.size, known.kind) != (block.size, block.kind):
                raise ValueError(f'state block {block.name!r} is declared twice, as '
                                 f'{known.kind.name} of size {known.size} and as '
                                 f'{block.kind.name} of size {block.size}')
        ordered = sorted(unique.values(), key=lambda block: block.kind)
        self._blocks: Tuple[StateBlock, ...] = tuple(ordered)
        self._slices: Dict[str, slice] = {}
        start = 0
        bounds = {kind: [None, None] for kind in StateKind}
        for block in ordered:
            self._slices[block.name] = slice(start, start + block.size)
            bound = bounds[block.kind]
            bound[0] = start if bound[0] is None else bound[0]
            start += block.size
            bound[1] = start
        self._size = start
        self._kinds = {}
        position = 0
        for kind in StateKind:
            low, high = bounds[kind]
            low = position if low is None else low
            high = low if high is None else high
            self._kinds[kind] = slice(low, high)
            position = high

    @property
    def size(self) -> int:
        """Return the length of the state vector."""
        return self._size

    @property
    def blocks(self) -> Tuple[StateBlock, ...]:
        """Return the blocks in layout order."""
        return self._blocks

    @property
    def names(self) -> Tuple[str, ...]:
        """Return the block names in layout order."""
        return tuple(block.name for block in self._blocks)

    @property
    def velocity(self) -> slice:
        """Return the slice of every VELOCITY block."""
        return self._kinds[StateKind.VELOCITY]

    @property
    def dynamic(self) -> slice:
        """Return the slice of the dynamic states (VELOCITY and COORDINATE blocks)."""
        return slice(0, self._kinds[StateKind.COORDINATE].stop)

    @property
    def integral(self) -> slice:
        """Return the slice of every INTEGRAL block."""
        return self._kinds[StateKind.INTEGRAL]

    def __contains__(self, name: str) -> bool:
        """Return whether the layout has a block ``name``."""
        return name in self._slices

    def __getitem__(self, name: str) -> slice:
        """
        Return the slice of block ``name``.

        Raises
        ------
        KeyError
            If there is no such block; the message lists the blocks there are.

        """
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f'no state block {name!r} in the layout (blocks: '
                           f'{", ".join(self.names)})') from None

    def zeros(self) -> np.ndarray:
        """Return a zero state vector, shape (size,)."""
        return np.zeros(self._size)

    def __repr__(self) -> str:
        """Return the blocks with their slices."""
        parts = ', '.join(f'{block.name}[{self._slices[block.name].start}:'
                          f'{self._slices[block.name].stop}]' for block in self._blocks)
        return f'StateLayout({parts})'
