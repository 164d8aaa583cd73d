"""Reading torch files without running code from them.

``torch.load`` unpickles, and a crafted pickle runs arbitrary code on load. Every
``.pt`` the project reads (policies, training checkpoints, warm starts) goes through
:func:`load_plain_torch_file`, which loads with ``weights_only=True``: only tensors,
numbers, strings, lists, tuples and dicts come back; anything else is refused in one
sentence before any of it is built. Writers keep to those types with
:func:`to_plain_data` (numpy arrays become tensors under a ``{"__numpy__": tensor}``
marker, numpy scalars Python numbers) and readers undo it with :func:`from_plain_data`.
"""

from __future__ import annotations

import os
import pickle
import re

import numpy as np
import torch

from viper_sim.errors import CheckpointError

NUMPY_MARKER = "__numpy__"


def load_plain_torch_file(path: str | os.PathLike, what: str):
    """``torch.load`` that never unpickles code: anything but plain data is refused in one sentence."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # torch's message is a page of advice (including how to allow the code); keep only what it would call.
        called = re.search(r"GLOBAL ([\w.]+)", str(exc))
        reason = f" (it would call {called.group(1)})" if called else ""
        raise CheckpointError(
            f"{path}: refused to load the {what}: it holds Python objects other than tensors, numbers, "
            f"strings, lists and dicts{reason}."
        ) from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: is a folder, not a {what}.") from None
    except Exception as exc:  # a torn, empty or foreign file
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: cannot read the {what} ({reason}).") from None


def to_plain_data(obj):
    """A copy that ``weights_only`` loading accepts: numpy arrays to marked tensors, numpy scalars to numbers."""
    if isinstance(obj, np.ndarray):
        # from_numpy shares memory; a read-only array (a view of a frozen map) is copied first.
        return {NUMPY_MARKER: torch.from_numpy(np.ascontiguousarray(obj) if obj.flags.writeable else obj.copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: to_plain_data(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_plain_data(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_plain_data(v) for v in obj)
    return obj


def from_plain_data(obj):
    """The inverse of :func:`to_plain_data`."""
    if isinstance(obj, dict):
        if len(obj) == 1 and NUMPY_MARKER in obj:
            return obj[NUMPY_MARKER].numpy()
        return {k: from_plain_data(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_plain_data(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(from_plain_data(v) for v in obj)
    return obj
