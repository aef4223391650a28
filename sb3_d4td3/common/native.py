"""Compiled helpers: C libraries built by ``setup.py`` next to their package and called through :mod:`ctypes`.

Each one is optional. Where it is missing (no compiler at install time) or ``SB3_D4TD3_PURE_PYTHON=1`` is set, its
caller runs its NumPy / PyTorch path, which computes the same values and stays the readable reference.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path

#: set to ``1`` to run every pure-Python path (tests of the fallbacks)
PURE_PYTHON_VAR = "SB3_D4TD3_PURE_PYTHON"


def pure_python() -> bool:
    """Whether :data:`PURE_PYTHON_VAR` asks for the pure-Python paths (set, and neither empty nor ``0``)."""
    return os.environ.get(PURE_PYTHON_VAR, "") not in ("", "0")


def find_library(package_dir: str | Path, name: str) -> Path | None:
    """The file of the compiled library ``name`` (``setup.py``'s extension name, last part) in ``package_dir``.

    :param package_dir: the folder of the package that ships it
    :param name: its file name without the platform suffix, e.g. ``"_quantile_huber"``
    :return: its path, or None when it is not built or :data:`PURE_PYTHON_VAR` is set
    """
    if pure_python():
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = Path(package_dir) / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def load_library(package_dir: str | Path, name: str) -> ctypes.CDLL | None:
    """The loaded library of :func:`find_library`, or None where that finds none."""
    path = find_library(package_dir, name)
    return None if path is None else ctypes.CDLL(str(path))
