"""
The cost of one generated control step: operations and bytes (report §6's FPGA trade-off).

The generator (:mod:`ssl_omni_control.control.firmware.codegen`) tallies every operation as
it writes it, into a :class:`StepCost`, so the figures are those of the code. What counts:

- multiply-accumulate: every multiplication, with or without its accumulation;
- addition: every addition or subtraction that is not a multiply's accumulation;
- comparison: every comparison (an absolute value is one, a running maximum one, a
  saturation or a clip two);
- division or square root: the limiter's one division (the law has no square root);
- shift (fixed point only): every rounding shift (its rounding addition included).

A step takes one of two paths: the current limit acts (scale, no integration) or it does not
(integrate). Each figure of :meth:`StepCost.worst` is the larger of the two paths'. Bytes are
for a 32-bit target (4-byte pointers, natural alignment) such as a Cortex-M4F.
"""

from dataclasses import dataclass, field
from typing import Dict, List, Sequence, Tuple

#: The operation categories, in the order they are printed.
CATEGORIES = ('multiply-accumulates', 'additions', 'comparisons', 'divisions or square roots',
              'shifts')
#: The paths of one step: common to both, or one of the two branches.
PATHS = ('common', 'limit acting', 'limit not acting')
#: Bytes and alignment of the C types the generated code uses, on a 32-bit target.
TARGET_TYPES = {'float': 4, 'int32_t': 4, 'int16_t': 2, 'int8_t': 1, 'uint8_t': 1,
                'uint32_t': 4, 'pointer': 4}


@dataclass
class StepCost:
    """Operation counts of one step, per path, and the bytes of state and tables."""

    counts: Dict[str, Dict[str, int]] = field(
        default_factory=lambda: {path: dict.fromkeys(CATEGORIES, 0) for path in PATHS})
    state_bytes: int = 0
    table_bytes: int = 0

    def add(self, category: str, count: int, path: str = 'common') -> None:
        """Count ``count`` operations of ``category`` on ``path``."""
        self.counts[path][category] += count

    def path_total(self, path: str) -> Dict[str, int]:
        """Return the counts of a whole step taking branch ``path``."""
        return {category: self.counts['common'][category] + self.counts[path][category]
                for category in CATEGORIES}

    def worst(self) -> Dict[str, int]:
        """Return, per category, the larger count of the two paths."""
        acting, idle = self.path_total('limit acting'), self.path_total('limit not acting')
        return {category: max(acting[category], idle[category]) for category in CATEGORIES}


def struct_bytes(members: Sequence[Tuple[str, int]],
                 sizes: Dict[str, int] = None) -> int:
    """
    Return sizeof a C struct of ``members`` ((C type, element count) in order).

    Natural alignment: each member at a multiple of its type's size, the whole padded to the
    largest member alignment (what GCC does on ARM and x86).
    """
    sizes = TARGET_TYPES if sizes is None else sizes
    offset = 0
    alignment = 1
    for type_name, count in members:
        size = sizes[type_name]
        alignment = max(alignment, size)
        offset = -(-offset // size) * size + size * count
    return -(-offset // alignment) * alignment


@dataclass(frozen=True)
class CostColumn:
    """One column of the cost table: a design, its cost, and whether it fits the format."""

    label: str
    cost: StepCost
    reference_cost: StepCost
    refusal: str = ''


def format_cost_table(columns: List[CostColumn], *, title: str) -> str:
    """Return the cost table: one row per figure, one column per design."""
    width = max(12, max(len(column.label) for column in columns) + 2)
    rows = [('multiply-accumulates', 'multiply-accumulates'), ('additions', 'additions'),
            ('comparisons', 'comparisons'),
            ('divisions or square roots', 'divisions or square roots'),
            ('shifts', 'shifts (fixed point)')]
    lines = [title, f'{"per step (worse of the two paths)":34s}'
             + ''.join(f'{column.label:>{width}s}' for column in columns)]
    fixed = any(column.cost.worst()['shifts'] for column in columns)
    for key, label in rows:
        if key == 'shifts' and not fixed:
            continue
        lines.append(f'{label:34s}' + ''.join(f'{column.cost.worst()[key]:>{width}d}'
                                              for column in columns))
    lines.append(f'{"bytes of state":34s}'
                 + ''.join(f'{column.cost.state_bytes:>{width}d}' for column in columns))
    lines.append(f'{"bytes of constant tables":34s}'
                 + ''.join(f'{column.cost.table_bytes:>{width}d}' for column in columns))
    lines.append(f'{"twist to wheels (MACs, once)":34s}'
                 + ''.join(f'{column.reference_cost.worst()["multiply-accumulates"]:>{width}d}'
                           for column in columns))
    lines.append(f'{"fits the format":34s}'
                 + ''.join(f'{"no" if column.refusal else "yes":>{width}s}'
                           for column in columns))
    for column in columns:
        if column.refusal:
            lines.append(f'  {column.label}: {column.refusal}')
    return '\n'.join(lines)
