"""Build hook: ship ``sb3_d4td3_hook.pth`` at the root of site-packages (all metadata lives in setup.cfg).

The ``.pth`` file installs the import hook of ``sb3_d4td3_hook.py`` (see that module). setuptools has no
option to put a file at the root of the wheel, so ``build_py`` copies it there: into ``build_lib`` for a
regular wheel, and into the editable wheel's root for ``pip install -e``.
"""

import os

from setuptools import setup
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


setup(cmdclass={"build_py": BuildPyWithPth})
