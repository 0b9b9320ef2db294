"""The paper's experiments, and any Gymnasium env, as tasks a recipe names; and a user's own.

What a task must offer a run is `neuroevo.tasks.protocol.Task` (and `StatefulTask` for a task
with a state of its own per run); each task here subclasses one of them. A recipe's
``task.name`` is a built-in task of ``TASKS``, a task an installed package declares in the
entry-point group ``neuroevo.tasks``, or ``"package.module:ClassName"`` (`find_task`). The
last two are code that reading the recipe imports and runs (see `neuroevo.recipe`).
"""
import dataclasses
import importlib
import inspect
from importlib.metadata import entry_points

from neuroevo.tasks.arm import ArmTask
from neuroevo.tasks.cart_pole import CartPoleTask
from neuroevo.tasks.gymnasium import GymnasiumTask
from neuroevo.tasks.protocol import StatefulTask, Task
from neuroevo.tasks.system_identification import SystemIdentificationTask

TASKS = {"cart_pole": CartPoleTask, "arm": ArmTask, "system_identification": SystemIdentificationTask,
         "gymnasium": GymnasiumTask}
ENTRY_POINTS = "neuroevo.tasks"  # the entry-point group of installed packages' tasks


def _imported(path):
    """The object ``"package.module:Name"`` names; ``ValueError`` saying what is missing."""
    module, _, name = path.partition(":")
    try:
        found = importlib.import_module(module)
    except ModuleNotFoundError as error:
        raise ValueError(f"no module named {error.name!r} (is it installed, or on PYTHONPATH?)") from None
    except Exception as error:  # noqa: BLE001 - the user's module, any failure of it
        raise ValueError(f"importing {module} raised {type(error).__name__}: {error}") from None
    try:
        return getattr(found, name)
    except AttributeError:
        raise ValueError(f"module {module} has no {name!r}") from None


def find_task(name):
    """The task class a recipe's ``task.name`` names (see the module docstring). A class found
    by import must be a dataclass (its fields are the ``[task]`` settings) subclassing
    `Task` with every abstract method implemented; ``ValueError`` otherwise, saying why."""
    if name in TASKS:
        return TASKS[name]
    installed = {point.name: point.value for point in entry_points(group=ENTRY_POINTS)}
    if name not in installed and ":" not in name:
        raise ValueError(f"must be one of {sorted(TASKS)}, an installed task ({', '.join(sorted(installed)) or 'none'}) "
                         f"or 'package.module:ClassName', got {name!r}")
    found = _imported(installed.get(name, name))
    if not (isinstance(found, type) and issubclass(found, Task)):
        raise ValueError(f"{name!r} is not a subclass of neuroevo.tasks.Task")
    if inspect.isabstract(found):
        raise ValueError(f"{name!r} does not implement {', '.join(sorted(found.__abstractmethods__))} "
                         "(neuroevo.tasks.protocol)")
    if not dataclasses.is_dataclass(found):
        raise ValueError(f"{name!r} must be a dataclass: its fields are the recipe's [task] settings")
    return found
