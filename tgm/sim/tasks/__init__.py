"""Task registry: one module per task, looked up by RLBench-style name."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:   # the registry itself imports no simulator (reports and gymnasium registration read it)
    from tgm.sim.tasks.base import Task

TASK_NAMES = (
    "open_drawer", "put_item_in_drawer", "slide_block_to_color_target", "push_buttons", "stack_blocks",
    "stack_cups", "close_jar", "meat_off_grill", "insert_onto_square_peg", "place_shape_in_shape_sorter",
    "turn_tap", "put_money_in_safe", "setup_chess", "wipe_desk",
    "drag_stick", "hockey", "place_wine_at_rack_location", "put_groceries_in_cupboard",
    "place_cups", "empty_dishwasher",
    "light_bulb_in", "sweep_to_dustpan_of_size",
)

# Where each task comes from in the paper: its Table I column (in the table's order), or the section it serves.
TABLE1_COLUMNS = {
    "close_jar": "Close Jar", "drag_stick": "Drag Stick", "insert_onto_square_peg": "Insert Peg",
    "meat_off_grill": "Meat off Grill", "open_drawer": "Open Drawer", "place_cups": "Place Cups",
    "place_wine_at_rack_location": "Place Wine", "push_buttons": "Push Buttons",
    "put_groceries_in_cupboard": "Put in Cupboard", "put_item_in_drawer": "Put in Drawer",
    "put_money_in_safe": "Put in Safe", "light_bulb_in": "Screw Bulb", "slide_block_to_color_target": "Slide Block",
    "place_shape_in_shape_sorter": "Sort Shape", "stack_blocks": "Stack Blocks", "stack_cups": "Stack Cups",
    "sweep_to_dustpan_of_size": "Sweep to Dustpan", "turn_tap": "Turn Tap",
}
OTHER_SOURCES = {
    "setup_chess": "Table III (colour inversion, dark objects)",
    "wipe_desk": "Sec. III-A (curvature-peak keyframes)",
    "hockey": "Sec. III-A (clearance offset)",
    "empty_dishwasher": "Sec. III-A (via-point keyframes)",
}


def paper_source(name: str) -> str:
    """``Table I: <column>`` or the paper section a task serves."""
    return f"Table I: {TABLE1_COLUMNS[name]}" if name in TABLE1_COLUMNS else OTHER_SOURCES.get(name, "-")


DARK_OBJECTS = "dark_objects"   # a task tag: its objects are dark on a dark background (Table III, colour inversion)


def task_tags(name: str) -> tuple[str, ...]:
    """What kind of task ``name`` is, as the tables group tasks (logged on a study's demos run, read by reports)."""
    from tgm.sim.colors import DARK_TASKS

    return (DARK_OBJECTS,) if name in DARK_TASKS else ()


class UnknownTaskError(ValueError):
    pass


def check_tasks(names) -> list[str]:
    names = list(names)
    unknown = [n for n in names if n not in TASK_NAMES]
    if unknown:
        raise UnknownTaskError(f"unknown task(s) {unknown}; valid tasks: {list(TASK_NAMES)}")
    return names


def get_task(name: str) -> Task:
    from tgm.sim.tasks.base import Task

    check_tasks([name])
    module = importlib.import_module(f"tgm.sim.tasks.{name}")
    for obj in vars(module).values():
        if isinstance(obj, type) and issubclass(obj, Task) and obj is not Task and obj.name == name:
            return obj()
    raise UnknownTaskError(f"module tgm.sim.tasks.{name} defines no Task named {name!r}")


def task_instructions(names) -> list[str]:
    """Every instruction of every variation of the named tasks (all paraphrases), sorted: the finite set a policy
    trained on these tasks is asked at evaluation, on training and test seeds alike."""
    out: set[str] = set()
    for name in check_tasks(names):
        task = get_task(name)
        for v in range(task.n_variations):
            out.update(task.instructions(v))
    return sorted(out)


def __getattr__(name):
    if name == "Task":
        from tgm.sim.tasks.base import Task

        return Task
    raise AttributeError(name)


__all__ = ["DARK_OBJECTS", "TASK_NAMES", "UnknownTaskError", "check_tasks", "get_task", "task_tags"]
