"""The grevit package as installed: its version, its documentation, and `cmake --install --component python`."""
import importlib.util
import inspect
import os
import re
import shutil
import site
import subprocess
import sys

import pytest

import grevit

SOURCE = os.environ.get("GREVIT_SOURCE_DIR",
                        os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
BINARY = os.environ.get("GREVIT_BINARY_DIR", os.path.join(SOURCE, "build"))
CMAKE = os.environ.get("GREVIT_CMAKE_COMMAND") or shutil.which("cmake")


def _load_site_dir():
    """python/site_dir.py (which python/CMakeLists.txt runs), loaded from its file: putting python/ on
    sys.path would let the source package python/grevit/ (no extension) shadow the built one."""
    spec = importlib.util.spec_from_file_location("site_dir", os.path.join(SOURCE, "python", "site_dir.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


site_dir = _load_site_dir()


def project_version():
    with open(os.path.join(SOURCE, "CMakeLists.txt")) as f:
        m = re.search(r"project\(\s*grevit\s+VERSION\s+([0-9][0-9.]*)", f.read())
    assert m, "no project(grevit VERSION ...) in CMakeLists.txt"
    return m.group(1)


def test_version_is_the_projects():
    assert grevit.__version__ == project_version()
    assert grevit._grevit.__version__ == grevit.__version__


def doc_text(obj, name):
    """obj's documentation without the signature line pybind11 puts first: pybind11 writes
    "name(...) -> T\n" for a function with no text and "name(...) -> T\n\ntext\n" for one with."""
    raw = obj.__doc__ or ""
    first, newline, rest = raw.partition("\n")
    if newline and first.startswith(name + "("):
        return rest.strip()
    return raw.strip()


def grevit_members():
    """(qualified name, object) of every public class, function, method and property of the package."""
    module_objects = [(name, getattr(grevit, name)) for name in grevit.__all__]
    module_objects += [(name, getattr(grevit._grevit, name)) for name in dir(grevit._grevit)
                       if not name.startswith("__")]
    module_objects += [(name, getattr(grevit.spaces, name)) for name in ("Box", "Discrete", "Dict")]
    seen = set()
    for name, obj in module_objects:
        # Only grevit's own: with Gymnasium installed the spaces are its classes.
        if not (inspect.isclass(obj) or callable(obj)) or not getattr(obj, "__module__", "grevit").startswith("grevit"):
            continue
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        yield name, obj
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") and attr != "__init__":
                    continue
                if isinstance(member, property) or callable(member) or inspect.ismethoddescriptor(member):
                    yield "%s.%s" % (name, attr), getattr(obj, attr)


def test_every_class_function_and_method_is_documented():
    members = list(grevit_members())
    names = {n for n, _ in members}
    # The walk itself reaches the bound classes' methods and properties, and the Python wrappers.
    for expected in ("PackingEnv.step", "PackingEnv.reset", "PackingEnv.placements", "VectorPackingEnv.step",
                     "Model.q_values", "Policy.act", "Policy.lookahead", "load_model", "pack_millimetres",
                     "heuristic", "PackingEnv.__init__", "write_sequences"):
        assert expected in names, expected
    undocumented = [n for n, obj in members if not doc_text(obj, n.rsplit(".", 1)[-1])]
    assert undocumented == []


def test_help_shows_the_environments_text():
    text = subprocess.run([sys.executable, "-c", "import grevit; help(grevit.PackingEnv)"], capture_output=True,
                          text=True, check=True, env=dict(os.environ, PAGER="cat", TERM="dumb")).stdout
    assert "One bin with the Gymnasium API" in text
    assert "the bin's heightmap" in text


def test_site_dir_is_where_the_interpreter_looks():
    # The interpreter's own prefix: its site directory (Debian: /usr -> lib/python3/dist-packages).
    searched = [os.path.abspath(p) for p in site.getsitepackages()]
    own = os.path.join(sys.prefix, site_dir.site_dir(sys.prefix))
    assert os.path.abspath(own) in searched
    # A prefix the interpreter knows nothing of: the conventional layout under it.
    assert site_dir.site_dir("/nonexistent/prefix") == os.path.join(
        "lib", "python%d.%d" % sys.version_info[:2], "site-packages")
    if site.ENABLE_USER_SITE:  # the user's prefix (~/.local): the user's site directory
        assert os.path.join(site.getuserbase(), site_dir.site_dir(site.getuserbase())) == site.getusersitepackages()
    if "/usr/local/lib/python%d.%d/dist-packages" % sys.version_info[:2] in searched:  # Debian's python3
        assert site_dir.site_dir("/usr/local") == "lib/python%d.%d/dist-packages" % sys.version_info[:2]


@pytest.mark.skipif(not CMAKE, reason="no cmake to install with")
def test_cmake_install_component_python(tmp_path):
    install_dir = _configured_install_dir()
    if os.path.isabs(install_dir):
        pytest.skip("GREVIT_PYTHON_INSTALL_DIR is absolute: --prefix does not move it")
    prefix = tmp_path / "prefix"
    # The install rules of `cmake --install BINARY --component python --prefix PREFIX`, run from
    # python/'s own script: the same rules, without the top-level script's rewrite of
    # BINARY/install_manifest_python.txt (the list of a real install's files).
    subprocess.run([CMAKE, "-DCMAKE_INSTALL_PREFIX=%s" % prefix, "-DCMAKE_INSTALL_COMPONENT=python",
                    "-P", os.path.join(BINARY, "python", "cmake_install.cmake")], check=True, stdout=subprocess.DEVNULL)
    installed = sorted(str(p.relative_to(prefix)) for p in prefix.rglob("*") if p.is_file())
    package_dir = os.path.join(install_dir, "grevit")
    assert [p for p in installed if not p.startswith(package_dir + os.sep)] == []
    names = {os.path.basename(p) for p in installed}
    assert {"__init__.py", "spaces.py"} <= names
    assert any(n.startswith("_grevit.") and n.endswith(".so") for n in names)
    # Imported from the install alone, from elsewhere: no build tree on the path.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(prefix / os.path.dirname(package_dir))
    out = subprocess.run([sys.executable, "-c", "import grevit; print(grevit.__version__, grevit.__file__); "
                          "e = grevit.PackingEnv(items='cut2'); e.reset(); print(e.num_actions)"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == project_version()
    assert out[1].startswith(str(prefix))
    assert out[2] == "600"


def _configured_install_dir():
    """The python component's destination as the build's CMake cache or site_dir.py gives it."""
    cache = os.path.join(BINARY, "CMakeCache.txt")
    prefix = "/usr/local"
    with open(cache) as f:
        for line in f:
            if line.startswith("GREVIT_PYTHON_INSTALL_DIR:") and line.split("=", 1)[1].strip():
                return line.split("=", 1)[1].strip()
            if line.startswith("CMAKE_INSTALL_PREFIX:"):
                prefix = line.split("=", 1)[1].strip()
    return site_dir.site_dir(prefix)
