"""Checkpoints: written atomically, and checked against the run's recipe before any use.

A checkpoint is a dict of plain data and tensors, read with ``torch.load(...,
weights_only=True)`` (no pickled object runs). Before a resumed run uses one, ``load`` checks
that the file is readable, that it holds exactly the expected keys with values of the expected
kinds, that its population has the shape, dtype and device the run's recipe gives, and that it
was written from the same recipe: the checkpoint stores the resolved recipe and its
``fingerprint``, a hash of everything a resumed run must keep (all but ``RESUMABLE``). A
checkpoint written before fingerprints existed has neither; it resumes against its folder's
recipe.toml as that file stands, every other check applied. Anything wrong is one
``CheckpointError`` naming the file and what to do.
"""
import hashlib
import json
import math
import warnings

import torch

from neuroevo.files import FileRefused, open_regular
from neuroevo.recipe import InputError

# What a resumed run may change: its budget and its logging; every other recipe key is the run's.
RESUMABLE = ("run.generations", "run.checkpoint_every")
FIELDS = {"population": torch.Tensor, "optimizer": dict, "history": list, "evaluations": int,
          "best": (dict, type(None)), "success_generation": (int, type(None)), "seed": int,
          "wall_time": (float, int)}
# absent from checkpoints written before fingerprints; "task": a stateful task's state (gymnasium)
OPTIONAL_FIELDS = {"recipe": dict, "fingerprint": str, "task": dict}
FIX = "restore checkpoint.pt from a copy, or start the run again with another --out"
# A checkpoint holds at most recipe.MAX_POPULATION x n genes of 8 bytes (run.MAX_POPULATION_GENES
# genes in all), twice with the optimizer's state, and its history: beyond this, not a checkpoint.
MAX_BYTES = 8 * 2**30


class CheckpointError(InputError):
    """A checkpoint that cannot be used, with the file and the remedy in the message."""


# Keys added to the recipe after run folders already existed, with the value every run had
# before: at that value such a key is left out of the fingerprint and of the comparison, so a
# checkpoint written before the key existed still resumes.
ADDED = {"run.champion": "fittest", "task.reward_shift": 0.0}


def kept(recipe):
    """The recipe without the keys a resumed run may change, nor an `ADDED` key at its old value."""
    def keeps(name, value):
        return name not in RESUMABLE and (name not in ADDED or value != ADDED[name])
    return {section: {key: value for key, value in table.items() if keeps(f"{section}.{key}", value)}
            for section, table in recipe.items()}


def fingerprint(recipe):
    """A hash of the resolved recipe's kept keys, written in every checkpoint."""
    text = json.dumps(kept(recipe), sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def changed_keys(old, new):
    """``section.key`` of every kept key whose value differs between two resolved recipes."""
    old, new = kept(old), kept(new)
    return [f"{section}.{key}" for section in sorted(set(old) | set(new))
            for key in sorted(set(old.get(section, {})) | set(new.get(section, {})))
            if old.get(section, {}).get(key) != new.get(section, {}).get(key)]


def read_data(path, what, fix):
    """The plain data of the ``torch.save`` file ``path`` (a regular file of at most
    ``MAX_BYTES``), read with ``weights_only=True``; one ``CheckpointError`` naming ``what``
    the file should be and ``fix``, the remedy, when it is not readable as such."""
    try:
        with open_regular(path, MAX_BYTES) as file, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's warnings on odd files: the error below says it
            return torch.load(file, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise CheckpointError(f"no {path.name} in {path.parent}; {fix}") from None
    except FileRefused as error:
        raise CheckpointError(f"{path} {error}, not {what}; {fix}") from None
    except Exception as error:  # noqa: BLE001 - torch.load fails in many ways on a damaged
        # file (UnpicklingError, EOFError, RuntimeError, ...), and some of its texts advise
        # unsafe loading: only the kind is shown
        raise CheckpointError(f"{path} is not a readable {what} ({type(error).__name__}: "
                              f"damaged, cut short, or another program's file); {fix}") from None


def _is_kind(value, kinds):
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    return isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)


def _check_fields(payload, path):
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path} holds a {type(payload).__name__}, not a neuroevo checkpoint; {FIX}")
    missing = [key for key in FIELDS if key not in payload]
    unknown = [key for key in payload if key not in FIELDS and key not in OPTIONAL_FIELDS]
    if missing or unknown:
        what = "; ".join(part for part in (missing and f"missing {', '.join(map(str, missing))}",
                                           unknown and f"unknown {', '.join(map(str, unknown))}") if part)
        raise CheckpointError(f"{path} is not a neuroevo checkpoint ({what}); {FIX}")
    for key, kinds in {**FIELDS, **OPTIONAL_FIELDS}.items():
        if key in payload and not _is_kind(payload[key], kinds):
            raise CheckpointError(f"{path}: its {key} is a {type(payload[key]).__name__}, "
                                  f"not what neuroevo writes; {FIX}")


def _check_tensor(name, tensor, shape, dtype, path):
    """A tensor of the run's layout, on the CPU, with finite values where it is real."""
    if not isinstance(tensor, torch.Tensor) or tensor.shape != shape or tensor.dtype != dtype \
            or tensor.device.type != "cpu":
        found = (f"{tuple(tensor.shape)} {tensor.dtype} on {tensor.device}"
                 if isinstance(tensor, torch.Tensor) else type(tensor).__name__)
        raise CheckpointError(f"{path}: its {name} is {found}, this run's recipe gives {tuple(shape)} "
                              f"{dtype}: the checkpoint is another run's; {FIX}")
    if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
        raise CheckpointError(f"{path}: its {name} has non-finite values; {FIX}")


def _check_counts(payload, path):
    numbers = {"seed": (0, 2**63 - 1), "evaluations": (0, math.inf),
               "success_generation": (0, len(payload["history"]) - 1)}
    for key, (lo, hi) in numbers.items():
        value = payload[key]
        if value is not None and not lo <= value <= hi:
            raise CheckpointError(f"{path}: its {key} is {value}, outside [{lo}, {hi}]; {FIX}")
    if not (math.isfinite(payload["wall_time"]) and payload["wall_time"] >= 0):
        raise CheckpointError(f"{path}: its wall_time is {payload['wall_time']}; {FIX}")
    if not all(isinstance(record, dict) for record in payload["history"]):
        raise CheckpointError(f"{path}: its history is not a list of generation records; {FIX}")


def _check_best(best, shape, dtype, path):
    if best is None:
        return
    # a stateful task's best also carries its merit and policy state (neuroevo/tasks/protocol.py)
    keys = set(best)
    if keys not in ({"genome", "fitness", "generation"}, {"genome", "fitness", "generation", "merit", "policy_state"}) \
            or not _is_kind(best["fitness"], (float, int)) or not math.isfinite(best["fitness"]):
        raise CheckpointError(f"{path}: its best controller record is not neuroevo's; {FIX}")
    _check_tensor("best genome", best["genome"], shape[1:], dtype, path)


def _check_recipe(payload, recipe, path):
    if "fingerprint" not in payload:  # written before fingerprints: the folder's recipe.toml rules
        return
    if payload["fingerprint"] == fingerprint(recipe):
        return
    saved = payload.get("recipe", {})
    keys = changed_keys(saved, recipe)
    if not keys:  # the stored recipe is this one: the fingerprint itself was altered
        raise CheckpointError(f"{path}: its recipe fingerprint does not match its recipe; {FIX}")
    first = keys[0]
    section, _, key = first.partition(".")
    was, now = saved.get(section, {}).get(key), recipe.get(section, {}).get(key)
    raise CheckpointError(
        f"{first} differs from the run in {path.parent} ({was!r} when it started, {now!r} now"
        f"{'; also ' + ', '.join(keys[1:]) if keys[1:] else ''}): a resumed run keeps its recipe "
        f"except {', '.join(RESUMABLE)}; undo the change in {path.parent / 'recipe.toml'}, "
        f"or start a new run with another --out")


def load(path, recipe, shape, dtype):
    """The checkpoint at ``path``, checked against the run's resolved ``recipe`` and its
    population's ``shape`` and ``dtype``; ``CheckpointError`` says what is wrong."""
    payload = read_data(path, "neuroevo checkpoint", FIX)
    _check_fields(payload, path)
    _check_recipe(payload, recipe, path)
    _check_tensor("population", payload["population"], shape, dtype, path)
    _check_best(payload["best"], shape, dtype, path)
    _check_counts(payload, path)
    return payload


def load_optimizer_state(optimizer, state, path, table):
    """``optimizer.load_state_dict(state)``, its refusal turned into one ``CheckpointError``;
    refused too when the state's hyperparameters are not those the optimizer was built with
    from the recipe's ``[optimizer]`` ``table`` (a resumed run keeps its recipe)."""
    built = [{k: v for k, v in group.items() if k != "params"} for group in optimizer.param_groups]
    try:
        optimizer.load_state_dict(state)
    except (ValueError, TypeError, KeyError, IndexError, RuntimeError) as error:
        detail = " ".join(f"{type(error).__name__}: {error}".split())  # one line
        raise CheckpointError(f"{path}: its optimizer state does not fit this run's "
                              f"{type(optimizer).__name__} ({detail}); {FIX}") from None
    loaded = [{k: v for k, v in group.items() if k != "params"} for group in optimizer.param_groups]
    differ = sorted({key for old, new in zip(built, loaded) for key in old if old[key] != new[key]})
    if differ:
        raise CheckpointError(f"{path}: its optimizer's {', '.join(differ)} differ from the recipe's "
                              f"optimizer.{differ[0]} = {table.get(differ[0])!r}; {FIX}")
