"""Prints where a package installed under PREFIX goes for this interpreter (python/CMakeLists.txt).

    python3 python/site_dir.py PREFIX

The answer is relative to PREFIX (so `cmake --install --prefix` moves it along). It is the
interpreter's own site directory under PREFIX when it has one there (whether or not it exists
yet): Debian's python3 searches /usr/local/lib/python3.X/dist-packages, which no sysconfig scheme
gives for the prefix /usr/local (its posix_local scheme appends "local" to the prefix /usr, and
posix_prefix says site-packages). Otherwise it is the posix_prefix layout under PREFIX
(lib/python3.X/site-packages), which the interpreter finds once it is on PYTHONPATH.
"""
import os
import site
import sys
import sysconfig


def site_dir(prefix):
    """The install directory of a package for `prefix`, relative to it."""
    prefix = os.path.abspath(prefix)
    searched = []
    if hasattr(site, "getsitepackages"):  # absent in some old virtualenvs' site module
        searched += site.getsitepackages()
    if site.ENABLE_USER_SITE and hasattr(site, "getusersitepackages"):  # the prefix ~/.local
        searched.append(site.getusersitepackages())
    searched.append(sysconfig.get_path("platlib"))
    for path in searched:
        relative = os.path.relpath(os.path.abspath(path), prefix)
        # Only prefix/lib*/...: the prefix /usr must not pick /usr/local/lib/... (another prefix's).
        if relative.split(os.sep)[0].startswith("lib"):
            return relative
    path = sysconfig.get_path("platlib", "posix_prefix", vars={"base": prefix, "platbase": prefix})
    return os.path.relpath(path, prefix)


if __name__ == "__main__":
    if len(sys.argv) != 2 or not sys.argv[1]:
        sys.exit("usage: %s PREFIX (the install prefix)" % sys.argv[0])
    print(site_dir(sys.argv[1]))
