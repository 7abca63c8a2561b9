"""The QP of one MPC step: its layout, its values, and the shift between steps."""

from cpjax.planning.qp.assemble import (
    QPData,
    QPInputs,
    assemble,
    assemble_batch,
    dense,
    goal_polygon,
)
from cpjax.planning.qp.layout import QPStructure, qp_structure, structure_for
from cpjax.planning.qp.shift import shift_index, shift_qp

__all__ = [
    "QPData",
    "QPInputs",
    "QPStructure",
    "assemble",
    "assemble_batch",
    "dense",
    "goal_polygon",
    "qp_structure",
    "shift_index",
    "shift_qp",
    "structure_for",
]
