"""Compiled helpers: C libraries built by ``setup.py`` next to their package and called through :mod:`ctypes`.

Each one is optional. Where it is missing (no compiler at install time) or ``SB3_D4TD3_PURE_PYTHON=1`` is set, its
caller runs its NumPy / PyTorch path, which computes the same values and stays the readable reference. Each library
exports ``<name>_abi()``, the version of its argument lists: one that does not return its caller's version (a build
left from another checkout, or from before the check) is not called, with a warning, so that stale code never runs
with the wrong arguments.
"""

from __future__ import annotations

import ctypes
import importlib.machinery
import os
import warnings
from pathlib import Path

#: set to ``1`` to run every pure-Python path (tests of the fallbacks)
PURE_PYTHON_VAR = "SB3_D4TD3_PURE_PYTHON"
#: how to build the libraries in place
BUILD_HINT = "build with `pip install -e . --no-build-isolation --no-deps` (needs a C compiler)"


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


def abi_mismatch(lib: ctypes.CDLL, name: str, abi: int) -> str | None:
    """Why ``lib`` is not the build its caller expects, or None when it is.

    :param lib: the loaded library
    :param name: its name as in :func:`find_library`; it exports ``<name without the leading _>_abi()``
    :param abi: the version of the argument lists the caller passes
    :return: None, or the reason (another version, or no version function: a build from before the check)
    """
    symbol = f"{name.lstrip('_')}_abi"
    try:
        version = getattr(lib, symbol)
    except AttributeError:
        return f"it has no {symbol}(), so it predates the version check"
    version.argtypes, version.restype = [], ctypes.c_int
    found = version()
    return None if found == abi else f"its {symbol}() is {found}, this package's is {abi}"


def open_library(package_dir: str | Path, name: str, abi: int) -> tuple[ctypes.CDLL | None, str]:
    """The library of :func:`find_library`, loaded and of its caller's ``abi`` (:func:`abi_mismatch`), or why not.

    :param package_dir: the folder of the package that ships it
    :param name: its file name without the platform suffix
    :param abi: the version of the argument lists the caller passes
    :return: ``(library, "")``, or ``(None, reason)``: :data:`PURE_PYTHON_VAR` set, not built, not loadable (a
        broken or foreign file) or stale; the last two end with :data:`BUILD_HINT`
    """
    path = find_library(package_dir, name)
    if path is None:
        return None, f"{PURE_PYTHON_VAR} is set" if pure_python() else f"{name} is not built in {package_dir}: {BUILD_HINT}"
    return _open(path, name, abi)


def _open(path: Path, name: str, abi: int) -> tuple[ctypes.CDLL | None, str]:
    """:func:`open_library` for a file that :func:`find_library` found."""
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as err:
        return None, f"{path} does not load ({err}): {BUILD_HINT}"
    stale = abi_mismatch(lib, name, abi)
    if stale is not None:
        return None, f"{path} is a stale build ({stale}): {BUILD_HINT}"
    return lib, ""


def load_library(package_dir: str | Path, name: str, abi: int) -> ctypes.CDLL | None:
    """The library of :func:`open_library`, or None: silently where it is not built (or
    :data:`PURE_PYTHON_VAR` is set), with a warning where a built file does not load or is stale; its caller then
    runs its Python path."""
    path = find_library(package_dir, name)
    if path is None:
        return None
    lib, reason = _open(path, name, abi)
    if lib is None:
        warnings.warn(f"{reason}; not used, its Python fallback runs", stacklevel=2)
    return lib
