"""The grevit wheel's build (pyproject.toml): the extension grevit._grevit is built by CMake.

build_ext configures this source tree into its own build directory (build/temp.*/cmake) with the
tests and benchmarks off, builds the grevit_python target, and copies the module it makes to where
setuptools packs the extension. CMAKE_ARGS (space-separated) adds configure arguments, e.g.
CMAKE_ARGS="-DGREVIT_NATIVE=ON" for code tuned to this machine's CPU (off by default: a wheel may be
installed on another machine; the library layers dispatch at run time either way).
CMAKE_BUILD_PARALLEL_LEVEL and CMAKE_CXX_COMPILER_LAUNCHER (ccache) are read by CMake itself.
"""
import glob
import os
import re
import shlex
import shutil
import subprocess
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = os.path.dirname(os.path.abspath(__file__))


def project_version():
    """project(grevit VERSION x.y.z) of the top-level CMakeLists.txt: the C++ package's version."""
    with open(os.path.join(ROOT, "CMakeLists.txt")) as f:
        m = re.search(r"project\(\s*grevit\s+VERSION\s+([0-9]+(?:\.[0-9]+)*)", f.read())
    if not m:
        sys.exit("setup.py: no project(grevit VERSION ...) in %s" % os.path.join(ROOT, "CMakeLists.txt"))
    return m.group(1)


class CMakeExtension(Extension):
    """An extension whose sources CMake knows (python/CMakeLists.txt), not setuptools."""

    def __init__(self, name, target):
        super().__init__(name, sources=[])
        self.target = target


class CMakeBuild(build_ext):
    """build_ext that configures and builds the CMake target of each CMakeExtension."""

    def build_extension(self, ext):
        if not isinstance(ext, CMakeExtension):
            return super().build_extension(ext)
        cmake = shutil.which("cmake")
        if not cmake:
            sys.exit("setup.py: cmake is needed to build grevit (Debian: apt-get install cmake, "
                     "or bash scripts/install_deps.sh)")
        build_dir = os.path.abspath(os.path.join(self.build_temp, "cmake"))
        configure = [cmake, "-S", ROOT, "-B", build_dir, "-DCMAKE_BUILD_TYPE=Release",
                     "-DGREVIT_BUILD_TESTS=OFF", "-DGREVIT_BUILD_BENCH=OFF", "-DGREVIT_BUILD_PYTHON=ON",
                     "-DGREVIT_NATIVE=OFF", "-DPython_EXECUTABLE=" + sys.executable]
        configure += shlex.split(os.environ.get("CMAKE_ARGS", ""))
        subprocess.run(configure, check=True)
        build = [cmake, "--build", build_dir, "--target", ext.target]
        if self.parallel and "CMAKE_BUILD_PARALLEL_LEVEL" not in os.environ:
            build += ["-j", str(self.parallel)]
        subprocess.run(build, check=True)
        built = glob.glob(os.path.join(build_dir, "python", "grevit", "_grevit*.so"))
        if len(built) != 1:
            sys.exit("setup.py: expected one _grevit*.so under %s, found %r"
                     % (os.path.join(build_dir, "python", "grevit"), built))
        destination = self.get_ext_fullpath(ext.name)
        os.makedirs(os.path.dirname(destination), exist_ok=True)
        shutil.copyfile(built[0], destination)


setup(
    version=project_version(),
    ext_modules=[CMakeExtension("grevit._grevit", target="grevit_python")],
    cmdclass={"build_ext": CMakeBuild},
)
