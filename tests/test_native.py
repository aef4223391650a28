"""The compiled libraries' version check (:mod:`sb3_d4td3.common.native`): a stale build is never called."""

import ctypes
import importlib.machinery
import warnings
from pathlib import Path

import pytest

from sb3_d4td3.common import bf16_adam, native, quantile_huber, soft_update
from sb3_d4td3.envs.l2m import osim_kernel

# (package module, library name, the version its caller passes)
LIBRARIES = [
    (soft_update, "_soft_update", soft_update.ABI),
    (bf16_adam, "_adam_bf16", bf16_adam.ABI),
    (quantile_huber, "_quantile_huber", quantile_huber.ABI),
    (osim_kernel, "_osim_kernel", osim_kernel.ABI),
]


class _Version:
    """A stand-in for a ctypes function returning ``value``."""

    def __init__(self, value: int) -> None:
        self.value = value

    def __call__(self) -> int:
        return self.value


class _FakeLibrary:
    """A stand-in for a loaded library: ``symbols`` maps names to stand-in functions."""

    def __init__(self, path: str, symbols: dict) -> None:
        self.path = path
        for symbol, function in symbols.items():
            setattr(self, symbol, function)


@pytest.mark.parametrize(("module", "name", "abi"), LIBRARIES, ids=[name for _, name, _ in LIBRARIES])
def test_built_libraries_are_the_version_their_callers_expect(module, name, abi):
    path = native.find_library(Path(module.__file__).parent, name)
    if path is None:
        pytest.skip(f"{name} is not built")
    assert native.abi_mismatch(ctypes.CDLL(str(path)), name, abi) is None
    assert native.abi_mismatch(ctypes.CDLL(str(path)), name, abi + 1) is not None


def test_abi_mismatch_names_the_reason():
    assert native.abi_mismatch(_FakeLibrary("x", {"lib_abi": _Version(3)}), "_lib", 3) is None
    assert "is 2, this package's is 3" in native.abi_mismatch(_FakeLibrary("x", {"lib_abi": _Version(2)}), "_lib", 3)
    assert "no lib_abi()" in native.abi_mismatch(_FakeLibrary("x", {}), "_lib", 3)


@pytest.fixture
def fake_build(tmp_path, monkeypatch):
    """A library file ``_lib`` in tmp_path whose loading gives a :class:`_FakeLibrary` with the given symbols."""
    monkeypatch.delenv(native.PURE_PYTHON_VAR, raising=False)
    (tmp_path / f"_lib{importlib.machinery.EXTENSION_SUFFIXES[0]}").write_bytes(b"")

    def build(symbols: dict) -> None:
        monkeypatch.setattr(native.ctypes, "CDLL", lambda path: _FakeLibrary(path, symbols))

    return build


def test_load_library_refuses_a_stale_build_with_a_warning(tmp_path, fake_build):
    fake_build({"lib_abi": _Version(1)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert native.load_library(tmp_path, "_lib", 1) is not None
    for symbols in ({"lib_abi": _Version(0)}, {}):  # another version; a build from before the check
        fake_build(symbols)
        with pytest.warns(UserWarning, match="stale build.*pip install -e"):
            assert native.load_library(tmp_path, "_lib", 1) is None


def test_a_library_file_that_does_not_load_is_refused_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.delenv(native.PURE_PYTHON_VAR, raising=False)
    (tmp_path / f"_lib{importlib.machinery.EXTENSION_SUFFIXES[0]}").write_bytes(b"not a shared library")
    lib, reason = native.open_library(tmp_path, "_lib", 1)
    assert lib is None and "does not load" in reason and reason.endswith(native.BUILD_HINT)
    with pytest.warns(UserWarning, match="does not load.*its Python fallback runs"):
        assert native.load_library(tmp_path, "_lib", 1) is None
    with warnings.catch_warnings():  # not built at all: the fallback, silently
        warnings.simplefilter("error")
        assert native.load_library(tmp_path, "_other", 1) is None
    assert "_other is not built" in native.open_library(tmp_path, "_other", 1)[1]
    monkeypatch.setenv(native.PURE_PYTHON_VAR, "1")
    assert native.open_library(tmp_path, "_lib", 1) == (None, f"{native.PURE_PYTHON_VAR} is set")


def test_a_stale_soft_update_kernel_falls_back_to_torch(fake_build, monkeypatch):
    import torch as th
    from stable_baselines3.common.utils import polyak_update

    if native.find_library(Path(soft_update.__file__).parent, "_soft_update") is None:
        pytest.skip("_soft_update is not built")
    fake_build({})  # every library file found loads as a build without a version function
    monkeypatch.setattr(soft_update, "_NATIVE", [])
    params, targets = [th.randn(5, 3)], [th.randn(5, 3)]
    expected = [targets[0].clone()]
    polyak_update(params, expected, 0.1)
    with pytest.warns(UserWarning, match="stale build"):
        soft_update.soft_update(params, targets, 0.1)
    assert soft_update._NATIVE == [None] and th.equal(targets[0], expected[0])


def test_a_stale_osim_kernel_is_not_loaded(fake_build):
    if native.find_library(Path(osim_kernel.__file__).parent, "_osim_kernel") is None:
        pytest.skip("_osim_kernel is not built")
    fake_build({"osim_kernel_abi": _Version(osim_kernel.ABI + 1)})
    lib, reason = osim_kernel._load()  # what the env's backend="c" raises and backend="auto" warns with
    assert lib is None and "stale build" in reason and "pip install -e" in reason
