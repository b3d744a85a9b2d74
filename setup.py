"""Build step: after copying the package, compile its numba kernels into the user's kernel cache
(``mocap_graph._jit.compile_kernels``), so the first run after ``pip install`` loads them instead
of compiling for about 1.5 minutes. Best effort: a failure is reported and the package still
installs (it then compiles on first use). ``MOCAP_GRAPH_PRECOMPILE=0`` skips it; editable installs
skip it (run ``mocap-graph compile-kernels`` there). All metadata is in pyproject.toml."""

import os
import subprocess
import sys

from setuptools import setup
from setuptools.command.build_py import build_py


class build_py_and_kernels(build_py):
    def run(self):
        super().run()
        if os.environ.get("MOCAP_GRAPH_PRECOMPILE", "1").strip() in ("0", "no", "false", "off"):
            return
        if getattr(self, "editable_mode", False):
            return
        code = ("import sys; sys.path.insert(0, {!r}); "
                "from mocap_graph._jit import compile_kernels; compile_kernels(verbose=True)"
                ).format(os.path.abspath(self.build_lib))
        try:
            rc = subprocess.run([sys.executable, "-c", code]).returncode
        except OSError as exc:
            rc = str(exc)
        if rc != 0:
            print(f"mocap_graph: compiling the kernels at install failed ({rc}); they compile on "
                  "first use instead", file=sys.stderr)


setup(cmdclass={"build_py": build_py_and_kernels})
