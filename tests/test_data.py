"""The data folder is found from wherever a test, example, notebook or command runs.

Each lookup runs in a fresh Python process with ``MOCAP_GRAPH_DATA`` removed from its
environment, its current directory set to a folder of a temporary layout, and the package
imported from a plain copy of ``mocap_graph/`` (as a non-editable install in site-packages would
be), so the folder beside the development checkout cannot be found by accident. The data
folders of these layouts are fakes (empty ``seed/`` or a README); no data is copied.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PROBE = r"""
import json, os, sys
import mocap_graph, mocap_graph.data as d
from mocap_graph.errors import DataNotFoundError
out = []
for cwd in [os.getcwd()] + sys.argv[1:]:   # the start folder, then each folder given
    os.chdir(cwd)
    try:
        root, err = str(d.data_root()), None
    except DataNotFoundError as exc:
        root, err = None, str(exc)
    out.append({"package": mocap_graph.__file__, "root": root, "error": err})
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A folder holding a copy of the package, standing in for a non-editable install."""
    site = tmp_path_factory.mktemp("site-packages")
    shutil.copytree(ROOT / "mocap_graph", site / "mocap_graph",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return site


def _env(site: Path | None, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MOCAP_GRAPH_DATA", "PYTHONPATH")}
    if site is not None:
        env["PYTHONPATH"] = str(site)
    env.update(extra)
    return env


def _probe(cwd: Path, site: Path, *more: Path, **extra: str) -> list[dict]:
    """data_root() as seen by a new process started in ``cwd`` (package from ``site``), then
    after it changes to each folder of ``more``: one result per folder."""
    p = subprocess.run([sys.executable, "-c", _PROBE, *map(str, more)], cwd=cwd,
                       env=_env(site, **extra), capture_output=True, text=True, timeout=300,
                       check=False)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    # the copy was imported, not the development checkout
    assert Path(out[0]["package"]).resolve().is_relative_to(site.resolve()), out[0]["package"]
    return out


def _fake_data(folder: Path, marker: str = "seed") -> Path:
    folder.mkdir(parents=True)
    if marker == "README.md":
        (folder / marker).write_text("fake data folder\n")
    else:
        (folder / marker).mkdir()
    return folder


def test_found_from_clone_root_and_its_subfolders(tmp_path, site):
    """<parent>/<clone> and <parent>/shared/data: found from notebooks/ (where the notebook kernel
    runs), from the clone's root (where pytest runs) and from a deeper folder."""
    clone = tmp_path / "parent" / "clone"
    data = _fake_data(tmp_path / "parent" / "shared" / "data")
    cwds = [clone / "notebooks", clone, clone / "examples" / "out"]
    for c in cwds:
        c.mkdir(parents=True, exist_ok=True)
    for cwd, out in zip(cwds, _probe(cwds[0], site, *cwds[1:]), strict=True):
        assert out["error"] is None, out["error"]
        assert Path(out["root"]) == data, (cwd, out["root"])


def test_found_two_levels_up(tmp_path, site):
    data = _fake_data(tmp_path / "shared" / "data", marker="README.md")
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    assert Path(_probe(cwd, site)[0]["root"]) == data


def test_nearest_qualifying_folder_wins(tmp_path, site):
    """The nearest ancestor's shared/data that holds the data layout wins; a nearer one that
    holds something else is passed over."""
    far = _fake_data(tmp_path / "shared" / "data")
    near = _fake_data(tmp_path / "w" / "shared" / "data")
    cwd = tmp_path / "w" / "x" / "y"
    cwd.mkdir(parents=True)
    (tmp_path / "w" / "x" / "shared" / "data").mkdir(parents=True)
    (tmp_path / "w" / "x" / "shared" / "data" / "notes.txt").write_text("unrelated\n")
    assert Path(_probe(cwd, site)[0]["root"]) == near
    shutil.rmtree(near)
    assert Path(_probe(cwd, site)[0]["root"]) == far


def test_environment_variable_is_the_only_place(tmp_path, site):
    """$MOCAP_GRAPH_DATA wins over a shared/data beside the current folder, and when it names a
    missing folder nothing else is tried."""
    _fake_data(tmp_path / "shared" / "data")
    explicit = _fake_data(tmp_path / "elsewhere" / "my_data")
    cwd = tmp_path / "clone"
    cwd.mkdir()
    assert Path(_probe(cwd, site, MOCAP_GRAPH_DATA=str(explicit))[0]["root"]) == explicit
    missing = tmp_path / "typo"
    out = _probe(cwd, site, MOCAP_GRAPH_DATA=str(missing))[0]
    assert out["root"] is None
    assert f"{missing} (missing)" in out["error"]
    assert "MOCAP_GRAPH_DATA is set" in out["error"]
    assert str(tmp_path / "shared" / "data") not in out["error"]


def test_nothing_found_names_every_place(tmp_path, site):
    cwd = tmp_path / "x" / "y"
    cwd.mkdir(parents=True)
    (tmp_path / "x" / "shared" / "data").mkdir(parents=True)  # exists, but holds no data
    out = _probe(cwd, site)[0]
    assert out["root"] is None, f"found {out['root']} (a real data folder above {tmp_path}?)"
    err = out["error"]
    assert f"{cwd / 'shared' / 'data'} (missing)" in err
    assert f"{tmp_path / 'x' / 'shared' / 'data'} (holds none of README.md, seed" in err
    assert f"{tmp_path / 'shared' / 'data'} (missing)" in err
    # ... and the walk up from the installed package
    assert f"{site / 'shared' / 'data'} (missing)" in err
    assert "MOCAP_GRAPH_DATA" in err and "<parent>/shared/data" in err


def test_notebook_kernel_finds_data_beside_the_clone(tmp_path, site):
    """A Jupyter kernel started as the notebook test starts it (metadata path = notebooks/),
    with MOCAP_GRAPH_DATA unset: it finds <parent>/shared/data."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nbs = tmp_path / "parent" / "clone" / "notebooks"
    nbs.mkdir(parents=True)
    data = _fake_data(tmp_path / "parent" / "shared" / "data")
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(
        "import os, mocap_graph, mocap_graph.data as d\n"
        "print('ENV', os.environ.get('MOCAP_GRAPH_DATA'))\n"
        "print('PKG', mocap_graph.__file__)\n"
        "print('ROOT', d.data_root())")]
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(nbs)}}).execute(env=_env(site))
    lines = dict(line.split(" ", 1) for o in nb.cells[0].outputs
                 for line in o.get("text", "").splitlines())
    assert lines["ENV"] == "None"
    assert Path(lines["PKG"]).resolve().is_relative_to(site.resolve())
    assert Path(lines["ROOT"]) == data


def test_example_finds_real_data_beside_a_clone(data_dir, tmp_path):
    """examples/example3.py run as a script from a subfolder of a layout whose only data is
    <parent>/shared/data (a link to the real folder), MOCAP_GRAPH_DATA unset: it reads the hand
    recording from there (its output names the file it read)."""
    pytest.importorskip("matplotlib")
    parent = tmp_path / "parent"
    (parent / "shared").mkdir(parents=True)
    (parent / "shared" / "data").symlink_to(data_dir, target_is_directory=True)
    cwd = parent / "clone" / "examples"
    cwd.mkdir(parents=True)
    env = _env(None, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "example3.py"), "--frames", "200"],
                       cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert p.returncode == 0, p.stderr
    assert f"from {parent / 'shared' / 'data' / 'seed' / 'hand_data.mat'}" in p.stdout
    assert (cwd / "example3.png").is_file()
