"""Recipes: one TOML file per experiment, read with ``tomllib`` and checked before any work.

A recipe has four tables::

    [task]        name = "cart_pole" | "arm" | "system_identification", then the task's settings
    [population]  size, and init_range for real genomes
    [optimizer]   name = "sga" | "mga" | "asaga", then that optimizer's keyword arguments
    [run]         generations, checkpoint_every, stop_on_success, figures

Unknown keys, wrong types and out-of-range values raise ``RecipeError`` naming the key. A
task's settings are the fields of its dataclass (``neuroevo.tasks``); an optimizer's are the
keyword arguments of its constructor, checked by constructing it.
"""
import dataclasses
import difflib
import inspect
import math
import tomllib
from pathlib import Path

SECTIONS = ("task", "population", "optimizer", "run")


class RecipeError(ValueError):
    """A recipe that cannot be run, with the offending key in the message."""


@dataclasses.dataclass(frozen=True)
class PopulationSettings:
    size: int = 100
    init_range: list = None  # [lo, hi] for real genomes; binary genomes are fair coin flips

    def __post_init__(self):
        if self.size < 2:
            raise RecipeError(f"population.size must be at least 2, got {self.size}")
        if self.init_range is not None and not (
                len(self.init_range) == 2 and all(map(math.isfinite, self.init_range))
                and self.init_range[0] < self.init_range[1]):
            raise RecipeError(f"population.init_range must be [lo, hi] with lo < hi, got {self.init_range}")


@dataclasses.dataclass(frozen=True)
class RunSettings:
    generations: int = 100
    checkpoint_every: int = 10  # generations between checkpoints (one is always written at the end)
    stop_on_success: bool = True  # stop at the first generation whose best meets the task's success test
    figures: bool = True  # draw figures/*.png at the end (tests turn it off: drawing is slow)

    def __post_init__(self):
        for name in ("generations", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise RecipeError(f"run.{name} must be at least 1, got {getattr(self, name)}")


def _suggest(key, known):
    close = difflib.get_close_matches(key, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_type(where, value, expected):
    if expected is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if expected is int and isinstance(value, bool) or not isinstance(value, expected):
        raise RecipeError(f"{where} must be of type {expected.__name__}, got {value!r}")
    return value


def build_settings(cls, table, section):
    """An instance of the dataclass ``cls`` from a recipe table, every key checked."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in table:
        if key not in fields:
            raise RecipeError(f"unknown key {section}.{key}{_suggest(key, fields)}; "
                              f"known keys: {', '.join(fields)}")
    values = {}
    for key, value in table.items():
        expected = fields[key].type
        values[key] = _check_type(f"{section}.{key}", value, expected)
    try:
        return cls(**values)
    except RecipeError:
        raise
    except (ValueError, TypeError) as error:
        raise RecipeError(f"[{section}]: {error}") from None


def check_optimizer_keys(optimizer_cls, table):
    """Refuse keys that are not keyword arguments of the optimizer's constructor."""
    known = [name for name, p in inspect.signature(optimizer_cls).parameters.items()
             if p.kind is p.KEYWORD_ONLY and name != "generator"]
    for key in table:
        if key not in known:
            raise RecipeError(f"unknown key optimizer.{key}{_suggest(key, known)}; "
                              f"{optimizer_cls.__name__} takes: {', '.join(known)}")


def parse_override(text):
    """``"section.key=value"`` to ``(section, key, value)``, the value read as TOML
    (a bare word that is not valid TOML is taken as a string)."""
    target, sep, raw = text.partition("=")
    section, dot, key = target.strip().partition(".")
    if not sep or not dot or section not in SECTIONS or not key:
        raise RecipeError(f"--set takes section.key=value with a section of {SECTIONS}, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key.strip(), value


# The recipes that ship with neuroevo: inside the package in an installed wheel (pyproject.toml
# maps the repository's recipes/ there), at the top of the repository in a checkout.
_PACKAGE = Path(__file__).resolve().parent
RECIPES = _PACKAGE / "recipes" if (_PACKAGE / "recipes").is_dir() else _PACKAGE.parent / "recipes"


def find_recipe(path):
    """``path`` itself when it names a ``.toml`` file or an existing path; otherwise the
    shipped recipe of that name (``"single_pole"`` is ``RECIPES / "single_pole.toml"``)."""
    path = Path(path)
    if path.suffix == ".toml" or path.exists():
        return path
    known = sorted(recipe.stem for recipe in RECIPES.glob("*.toml"))
    if str(path) not in known:
        raise RecipeError(f"no recipe file {path} and no shipped recipe of that name"
                          f"{_suggest(str(path), known)}; shipped recipes: {', '.join(known)}")
    return RECIPES / f"{path}.toml"


def load_recipe(path, overrides=()):
    """The recipe at ``path`` (or the shipped recipe of that name, see ``find_recipe``) as a
    dict of its four tables, with ``--set`` overrides applied."""
    path = find_recipe(path)
    try:
        recipe = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RecipeError(f"no recipe at {path}") from None
    except tomllib.TOMLDecodeError as error:
        raise RecipeError(f"{path} is not valid TOML: {error}") from None
    for section in recipe:
        if section not in SECTIONS:
            raise RecipeError(f"unknown table [{section}]{_suggest(section, SECTIONS)}; "
                              f"a recipe has {', '.join(SECTIONS)}")
    recipe = {section: dict(recipe.get(section, {})) for section in SECTIONS}
    for text in overrides:
        section, key, value = parse_override(text)
        recipe[section][key] = value
    for section in ("task", "optimizer"):
        if "name" not in recipe[section]:
            raise RecipeError(f"{section}.name is required")
    return recipe


def _toml_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)


def dump_recipe(recipe):
    """TOML text of a resolved recipe (tables of scalars and lists), readable by ``load_recipe``."""
    lines = []
    for section in SECTIONS:
        lines.append(f"[{section}]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in recipe[section].items()]
        lines.append("")
    return "\n".join(lines)
