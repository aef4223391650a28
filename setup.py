"""Build hooks (all metadata lives in setup.cfg): ship ``sb3_d4td3_hook.pth`` at the root of site-packages, and
compile the C kernels.

The ``.pth`` file installs the import hook of ``sb3_d4td3_hook.py`` (see that module). setuptools has no
option to put a file at the root of the wheel, so ``build_py`` copies it there: into ``build_lib`` for a
regular wheel, and into the editable wheel's root for ``pip install -e``.

Each ``<package>/csrc/<name>.c`` becomes ``<package>/_<name>*.so`` (in place for ``pip install -e``), a plain shared
library loaded with ctypes (no Python API, no MuJoCo header; :mod:`sb3_d4td3.common.native`): the ``"osim"``
dynamics' step (``envs/l2m/osim_kernel.py``), the quantile Huber loss's sums (``common/quantile_huber.py``), the
bf16 Adam step (``common/bf16_adam.py``) and the soft update (``common/soft_update.py``); the last two share
``common/csrc/bf16.h``. All are optional: without a compiler the install goes on, and their
callers run the NumPy / PyTorch code.
"""

import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

PTH = "sb3_d4td3_hook.pth"
HERE = os.path.dirname(os.path.abspath(__file__))


class BuildPyWithPth(build_py):
    """``build_py`` that also places :data:`PTH` at the root of the (editable or regular) wheel."""

    def run(self) -> None:
        super().run()
        self.mkpath(self.build_lib)
        self.copy_file(os.path.join(HERE, PTH), os.path.join(self.build_lib, PTH), preserve_mode=False)
        if getattr(self, "editable_mode", False):
            # editable_wheel points `install_lib` at the unpacked editable wheel; build_lib is not shipped.
            wheel_root = self.get_finalized_command("install").install_lib
            self.copy_file(os.path.join(HERE, PTH), os.path.join(wheel_root, PTH), preserve_mode=False)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        return [*super().get_outputs(include_bytecode), os.path.join(self.build_lib, PTH)]


class BuildCtypesExt(build_ext):
    """``build_ext`` for ctypes libraries: portable flags, no ``PyInit_`` export."""

    def build_extension(self, ext: Extension) -> None:
        if self.compiler.compiler_type == "unix":
            # no -march=native (wheels run elsewhere); no FMA contraction: NumPy's roundings, operation by operation;
            # -fno-math-errno only lets sqrt inline (errno is never read)
            ext.extra_compile_args = ["-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno"]
            ext.libraries = ["m"]
        super().build_extension(ext)

    def get_export_symbols(self, ext: Extension) -> list[str]:
        return ext.export_symbols  # not a Python module: there is no PyInit_ function to export


BF16 = ["sb3_d4td3/common/csrc/bf16.h"]  # the header the bfloat16 kernels share
KERNELS = [
    Extension("sb3_d4td3.envs.l2m._osim_kernel", sources=["sb3_d4td3/envs/l2m/csrc/osim_kernel.c"], optional=True),
    Extension("sb3_d4td3.common._quantile_huber", sources=["sb3_d4td3/common/csrc/quantile_huber.c"], optional=True),
    Extension("sb3_d4td3.common._adam_bf16", sources=["sb3_d4td3/common/csrc/adam_bf16.c"], depends=BF16, optional=True),
    Extension("sb3_d4td3.common._soft_update", sources=["sb3_d4td3/common/csrc/soft_update.c"], depends=BF16, optional=True),
]

setup(cmdclass={"build_py": BuildPyWithPth, "build_ext": BuildCtypesExt}, ext_modules=KERNELS)
