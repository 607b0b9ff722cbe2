"""Language instructions for the three SpiRob tasks: templates, sampling and a keyword parser.

Every instruction names exactly what the success check needs: a curling direction (packing) or a
target object as "<colour> <shape name>" (reaching, grasping), using the canonical names of
``spirob.scene.SHAPE_NAMES`` so the segmenter and the policy see one vocabulary.

Two disjoint template sets exist per task:

* ``TRAIN_TEMPLATES``: the phrasings used for training *and* for the paper's held-out test
  conditions (the paper holds out conditions, not wording);
* ``HELDOUT_TEMPLATES``: phrasings never used in training, to test generalisation to unseen
  wording (``sample_conditions(..., phrasing="heldout")``).

``parse_instruction`` recovers task, direction, colour and shape from any phrasing of either set
(and from free text using the same keywords); tests use it to prove every template is unambiguous.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

import numpy as np

from spirob.scene import SHAPE_NAMES, Colour, Direction, ObjectSpec, Shape, Task


class Phrasing(str, Enum):
    TRAIN = "train"
    HELDOUT = "heldout"


#: Placeholders: ``{direction}`` -> "left"/"right"; ``{object}`` -> "green hexagonal prism".
TRAIN_TEMPLATES: dict[Task, tuple[str, ...]] = {
    Task.PACKING: (
        "curl to the {direction}",
        "curl up to the {direction}",
        "pack to the {direction}",
        "coil up towards the {direction}",
        "roll up to the {direction} side",
        "curl your body to the {direction}",
    ),
    Task.REACHING: (
        "reach the {object}",
        "reach {object}",
        "touch the {object}",
        "move your tip to the {object}",
        "go to the {object}",
        "bring your tip close to the {object}",
    ),
    Task.GRASPING: (
        "grasp the {object}",
        "grasp {object}",
        "wrap around the {object}",
        "grab the {object}",
        "hold the {object}",
        "wrap your body around the {object}",
    ),
}

HELDOUT_TEMPLATES: dict[Task, tuple[str, ...]] = {
    Task.PACKING: (
        "wind yourself into a tight spiral on the {direction}",
        "please fold up compactly towards your {direction}",
        "make a coil on the {direction}",
    ),
    Task.REACHING: (
        "approach the {object}",
        "put the end of your body next to the {object}",
        "stretch out towards the {object}",
    ),
    Task.GRASPING: (
        "encircle the {object}",
        "take hold of the {object}",
        "coil yourself around the {object}",
    ),
}


def templates(task: Task | str, phrasing: Phrasing | str = Phrasing.TRAIN) -> tuple[str, ...]:
    """The template set for a task and phrasing ("train" or "heldout")."""
    task = Task(task)
    try:
        phrasing = Phrasing(phrasing)
    except ValueError:
        raise ValueError(f"phrasing: unknown value {phrasing!r} (expected 'train' or 'heldout')") from None
    return (TRAIN_TEMPLATES if phrasing is Phrasing.TRAIN else HELDOUT_TEMPLATES)[task]


def make_instruction(
    task: Task | str,
    *,
    direction: Direction | str | None = None,
    target: ObjectSpec | None = None,
    rng: np.random.Generator | None = None,
    template: int | None = None,
    phrasing: Phrasing | str = Phrasing.TRAIN,
) -> str:
    """Fill one template: ``template`` picks it by index, otherwise ``rng`` draws one (or index 0)."""
    task = Task(task)
    options = templates(task, phrasing)
    if template is None:
        template = int(rng.integers(len(options))) if rng is not None else 0
    if not 0 <= template < len(options):
        raise ValueError(f"template: index {template} out of range for {len(options)} {task.value} templates")
    if task is Task.PACKING:
        if direction is None:
            raise ValueError("direction: a packing instruction needs a direction (left/right)")
        return options[template].format(direction=Direction(direction).value)
    if target is None:
        raise ValueError(f"target: a {task.value} instruction needs a target object")
    return options[template].format(object=target.name)


def template_of(text: str, task: Task | str) -> tuple[Phrasing, int, str] | None:
    """Which of ``task``'s templates (either phrasing set) worded ``text``: (phrasing, index,
    template), or None for free text. Lets an evaluation break success down per wording."""
    task = Task(task)
    obj = "(?:{}) (?:{})".format("|".join(c.value for c in Colour), "|".join(map(re.escape, SHAPE_NAMES.values())))
    direction = "(?:{})".format("|".join(d.value for d in Direction))
    for phrasing in Phrasing:
        for i, t in enumerate(templates(task, phrasing)):
            pattern = re.escape(t).replace(re.escape("{direction}"), direction).replace(re.escape("{object}"), obj)
            if re.fullmatch(pattern, text.strip()):
                return phrasing, i, t
    return None


# ----- parsing ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParsedInstruction:
    """What an instruction asks for; ``None`` where the text does not say."""

    task: Task | None
    direction: Direction | None = None
    colour: Colour | None = None
    shape: Shape | None = None


_SHAPE_WORDS: tuple[tuple[str, Shape], ...] = (
    # longest first, so "hexagonal prism" wins over a bare "prism"
    (SHAPE_NAMES[Shape.HEXAGONAL_PRISM], Shape.HEXAGONAL_PRISM),
    (SHAPE_NAMES[Shape.RECTANGULAR_PRISM], Shape.RECTANGULAR_PRISM),
    ("hexagon", Shape.HEXAGONAL_PRISM),
    ("box", Shape.RECTANGULAR_PRISM),
    ("cuboid", Shape.RECTANGULAR_PRISM),
    (SHAPE_NAMES[Shape.PENTAGRAM], Shape.PENTAGRAM),
    ("star", Shape.PENTAGRAM),
    (SHAPE_NAMES[Shape.CYLINDER], Shape.CYLINDER),
)
_GRASP_WORDS = re.compile(r"\b(grasp|grab|wrap|hold|encircle|around|enclose|embrace)\b")
_PACK_WORDS = re.compile(r"\b(curl|coil|pack|roll|wind|fold|spiral)\b")


def parse_instruction(text: str) -> ParsedInstruction:
    """Keyword parse: an object phrase means reaching/grasping (grasp verbs decide), else packing."""
    low = " " + re.sub(r"[^a-z ]+", " ", text.lower()) + " "
    colour = next((c for c in Colour if f" {c.value} " in low), None)
    shape = next((s for word, s in _SHAPE_WORDS if f" {word} " in low), None)
    direction = None
    if re.search(r"\bleft(wards?)?\b", low):
        direction = Direction.LEFT
    elif re.search(r"\bright(wards?)?\b", low):
        direction = Direction.RIGHT
    if shape is not None or colour is not None:
        task = Task.GRASPING if _GRASP_WORDS.search(low) else Task.REACHING
        return ParsedInstruction(task, None, colour, shape)
    if direction is not None or _PACK_WORDS.search(low):
        return ParsedInstruction(Task.PACKING, direction)
    return ParsedInstruction(None)
