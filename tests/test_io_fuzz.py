"""Fuzz the file readers with seeded mutations of the real files in the data folder.

Every real C3D, TRC, MOT and ``.osim`` (and the OpenSim marker-set XML, read through
``import_osim(..., marker_set=...)``) is mutated: byte flips, truncation, duplicated and
deleted lines, huge and non-finite numbers, random garbage. The cases run in a few child
processes (one per format, many cases each), so a reader that kills the interpreter (a native
crash in ezc3d) or hangs is seen as a signal or a timeout of the child instead of taking pytest
down. Each case prints a one-line verdict; the parent asserts that every case ended with a
result or a ``mocap_graph.errors`` exception: not another exception type, not a signal, not a
timeout. When a child dies, its unfinished cases are rerun one per process to name the culprit.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocap_graph.io._c3d_check import check_c3d

N_PER_FORMAT = 200  # mutations per format, spread over its real files
CHILD_TIMEOUT = 240.0  # seconds for one child's batch (a hang is far longer than a batch's reads)
ONE_TIMEOUT = 60.0  # seconds for one case rerun alone

# The child: read each case, print "VERDICT <i> OK|MG <class>|BAD <class>: <message>".
_CHILD = r"""
import json, sys, warnings
warnings.simplefilter("ignore")
from mocap_graph.errors import MocapGraphError
from mocap_graph.io import import_osim, read_c3d, read_csv_markers, read_mot, read_sto_quaternions, read_trc, read_tsv
cases = json.load(open(sys.argv[1]))
for i, kind, path, extra in cases:
    print(f"START {i}", flush=True)
    try:
        if kind == "c3d":
            read_c3d(path)
        elif kind == "trc":
            read_trc(path)
        elif kind == "mot":
            read_mot(path)
        elif kind == "osim":
            import_osim(path)
        elif kind == "markerset":
            import_osim(extra, marker_set=path)
        elif kind == "tsv":
            read_tsv(path)
        elif kind == "csv":
            read_csv_markers(path)
        elif kind == "stoq":
            read_sto_quaternions(path)
        verdict = "OK"
    except MocapGraphError as exc:
        verdict = f"MG {type(exc).__name__}"
    except BaseException as exc:
        verdict = f"BAD {type(exc).__name__}: {str(exc)[:300]!r}"
    print(f"VERDICT {i} {verdict}", flush=True)
"""


# ------------------------------------------------------------------------------- mutations
_NUM = re.compile(rb"-?\d+\.?\d*(?:[eE][-+]?\d+)?")
_HUGE = [b"1e400", b"-1e400", b"inf", b"-inf", b"nan", b"9" * 400, b"1.7976931348623157e309",
         b"1e-400", b"0x1F", b"1,5", b"--1", b"1e", b"."]


def _flip(rng, b: bytes, lo: int = 0, hi: int | None = None) -> bytes:
    d = bytearray(b)
    hi = len(d) if hi is None else min(hi, len(d))
    for _ in range(int(rng.integers(1, 9))):
        d[int(rng.integers(lo, hi))] = int(rng.integers(0, 256))
    return bytes(d)


def _truncate(rng, b: bytes) -> bytes:
    return b[:int(rng.integers(0, len(b)))]


def _garbage(rng, b: bytes) -> bytes:
    at = int(rng.integers(0, len(b)))
    junk = rng.integers(0, 256, int(rng.integers(1, 200))).astype(np.uint8).tobytes()
    return b[:at] + junk + b[at + int(rng.integers(0, 50)):]


def _lines(rng, b: bytes, how: str) -> bytes:
    ls = b.split(b"\n")
    k = int(rng.integers(0, len(ls)))
    n = int(rng.integers(1, 4))
    if how == "dup":
        ls[k:k] = ls[k:k + n]
    elif how == "del":
        del ls[k:k + n]
    else:  # swap two lines
        j = int(rng.integers(0, len(ls)))
        ls[k], ls[j] = ls[j], ls[k]
    return b"\n".join(ls)


def _huge(rng, b: bytes) -> bytes:
    """Replace 1..3 numbers of the text (the first after random offsets) with a huge,
    non-finite or malformed one."""
    out = b
    for _ in range(int(rng.integers(1, 4))):
        m = _NUM.search(out, int(rng.integers(0, len(out))))
        if m is None:
            continue
        out = out[:m.start()] + _HUGE[int(rng.integers(0, len(_HUGE)))] + out[m.end():]
    return out


def _text_mutation(rng, b: bytes) -> bytes:
    op = int(rng.integers(0, 8))
    if op == 0:
        return _flip(rng, b)
    if op == 1:
        return _flip(rng, b, 0, 2000)  # the header and the first rows / elements
    if op == 2:
        return _truncate(rng, b)
    if op == 3:
        return _lines(rng, b, "dup")
    if op == 4:
        return _lines(rng, b, "del")
    if op == 5:
        return _lines(rng, b, "swap")
    if op == 6:
        return _huge(rng, b)
    return _garbage(rng, b)


def _c3d_mutation(rng, b: bytes, data_start: int, offsets: list[int]) -> bytes:
    op = int(rng.integers(0, 7))
    if op <= 1:
        return _flip(rng, b, 0, data_start)  # header and parameter section: where ezc3d can crash
    if op == 2:
        return _flip(rng, b, 0, 512)  # the header block
    if op == 3:
        return _flip(rng, b)  # anywhere (mostly the data section)
    if op == 4:
        return _truncate(rng, b)
    if op == 5:  # a huge / extreme value written into a parameter's data
        d = bytearray(b)
        at = offsets[int(rng.integers(0, len(offsets)))]
        d[at:at + 4] = [b"\xff\xff\xff\xff", b"\xff\x7f\xff\x7f", b"\x00\x00\x80\x7f", b"\x00\x00\xc0\x7f",
                        b"\x00\x80\x00\x80"][int(rng.integers(0, 5))]
        return bytes(d[:len(b)])
    return _garbage(rng, b[:data_start]) + b[data_start:]


def _short_c3d(b: bytes, n_frames: int = 20) -> bytes:
    """The real C3D cut to its first ``n_frames`` frames, header and POINT:FRAMES updated: the
    same header and parameter section (where the crashes are) at a twentieth of the size."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "x.c3d"
        src.write_bytes(b)
        lay = check_c3d(src)
    end = "<" if lay.processor != "MIPS" else ">"
    out = bytearray(b[:lay.data_start + n_frames * lay.frame_bytes])
    out[8:10] = np.array(lay.first_frame + n_frames - 1, end + "u2").tobytes()
    at = lay.offsets["POINT:FRAMES"]
    out[at:at + 2] = np.array(n_frames, end + "i2").tobytes()
    return bytes(out)


def _real_files(data_dir: Path) -> dict[str, list[Path]]:
    found: dict[str, list[Path]] = {"c3d": [], "trc": [], "mot": [], "osim": [], "markerset": []}
    for p in sorted(data_dir.rglob("*")):
        suf = p.suffix.lower()
        if not p.is_file():
            continue
        if suf == ".c3d":
            found["c3d"].append(p)
        elif suf == ".trc":
            found["trc"].append(p)
        elif suf in (".mot", ".sto"):
            found["mot"].append(p)
        elif suf == ".osim":
            found["osim"].append(p)
        elif suf == ".xml" and b"<MarkerSet" in p.read_bytes()[:4000]:
            found["markerset"].append(p)
    return found


def _derived_files(data_dir: Path, out: Path) -> dict[str, list[Path]]:
    """Formats with no real file in the data folder (Qualisys TSV, plain CSV, OpenSense
    quaternion .sto), written from the real walking trial's first 60 frames: TSV with its column
    header, CSV by ``write_csv`` with units in the names, quaternions from its coordinates."""
    from mocap_graph.io import read_trc, write_csv

    d = read_trc(data_dir / "opensim_gait2354" / "subject01_walk1.trc")
    T = 60
    Y = np.where(np.isnan(d.Y[:T]), 0.0, d.Y[:T])
    hdr = [f"NO_OF_FRAMES\t{T}", "NO_OF_CAMERAS\t6", f"NO_OF_MARKERS\t{d.n_markers}", f"FREQUENCY\t{d.rate:g}",
           "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--", "TIME_STAMP\t2024-01-01, 10:00:00\t1.0",
           "DATA_INCLUDED\t3D", "MARKER_NAMES\t" + "\t".join(d.labels),
           "Frame\tTime\t" + "\t".join(f"{lab} {a}" for lab in d.labels for a in "XYZ")]
    rows = [f"{i + 1}\t{d.time[i]:.5f}\t" + "\t".join(f"{x:.3f}" for x in Y[i]) for i in range(T)]
    tsv = out / "walk_src.tsv"
    tsv.write_text("\n".join(hdr + rows) + "\n")
    cols = [f"{lab}_{a}" for lab in d.labels for a in "XYZ"]
    csvp = write_csv(out / "walk_src.csv", cols, d.Y[:T], time=d.time[:T], units={c: d.units for c in cols})
    P = d.positions()[:T, :8]
    q = np.concatenate([np.ones((T, 8, 1)), np.nan_to_num(P) / 3000.0], axis=2)
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    lines = [f"DataRate={d.rate:f}", "DataType=Quaternion", "version=3", "OpenSimVersion=4.1", "endheader",
             "time\t" + "\t".join(f"imu_{j}" for j in range(8))]
    lines += [f"{d.time[i]:g}\t" + "\t".join(",".join(repr(float(c)) for c in q[i, j]) for j in range(8))
              for i in range(T)]
    stoq = out / "orient_src.sto"
    stoq.write_text("\n".join(lines) + "\n")
    return {"tsv": [tsv], "csv": [csvp], "stoq": [stoq]}


def _make_cases(data_dir: Path, out: Path, kinds: tuple[str, ...], seed: int) -> list[list]:
    files = _real_files(data_dir)
    if any(k in ("tsv", "csv", "stoq") for k in kinds):
        files.update(_derived_files(data_dir, out))
    rng = np.random.default_rng(seed)
    cases: list[list] = []
    for kind in kinds:
        srcs = files[kind]
        assert srcs, f"no real {kind} file under {data_dir}"
        n = N_PER_FORMAT if kind != "markerset" else N_PER_FORMAT // 4
        model = str(files["osim"][0]) if files["osim"] else ""
        raw = {src: src.read_bytes() for src in srcs}
        layouts = {src: check_c3d(src) for src in srcs} if kind == "c3d" else {}
        short = {src: _short_c3d(raw[src]) for src in srcs} if kind == "c3d" else {}
        for j in range(n):
            src = srcs[j % len(srcs)]
            b = raw[src]
            if kind == "c3d":
                lay = layouts[src]
                # 1 in 8 mutates the whole real file (data-section flips, truncation at any
                # frame); the others its 20-frame copy, whose header and parameters are the same
                base = b if j % 8 == 0 else short[src]
                mb = _c3d_mutation(rng, base, lay.data_start, sorted(lay.offsets.values()))
            else:
                mb = _text_mutation(rng, b)
            p = out / f"{kind}_{j:03d}{src.suffix}"
            p.write_bytes(mb)
            cases.append([len(cases), kind, str(p), model])
    return cases


# ------------------------------------------------------------------------------- running
def _run_batch(cases: list[list], work: Path, timeout: float) -> tuple[dict[int, str], str]:
    """Run cases in one child; (verdicts by case index, how the child ended)."""
    spec = work / f"cases_{cases[0][0]}_{len(cases)}.json"
    spec.write_text(json.dumps(cases))
    env = dict(os.environ, PYTHONFAULTHANDLER="0", NUMBA_DISABLE_JIT=os.environ.get("NUMBA_DISABLE_JIT", "0"))
    try:
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(spec)], capture_output=True, text=True,
                              timeout=timeout, env=env, stdin=subprocess.DEVNULL)
        out, end = proc.stdout, ("ok" if proc.returncode == 0 else f"exit status {proc.returncode}")
    except subprocess.TimeoutExpired as exc:
        raw = exc.stdout or b""
        out = raw.decode() if isinstance(raw, bytes) else raw
        end = f"timeout after {timeout:g} s"
    verdicts = {}
    for line in out.splitlines():
        if line.startswith("VERDICT "):
            _, i, v = line.split(" ", 2)
            verdicts[int(i)] = v
    return verdicts, end


def _fuzz(data_dir: Path, tmp_path: Path, kinds: tuple[str, ...], seed: int) -> dict[str, int]:
    cases = _make_cases(data_dir, tmp_path, kinds, seed)
    verdicts, end = _run_batch(cases, tmp_path, CHILD_TIMEOUT)
    problems: list[str] = []
    if end != "ok":
        # the child died (signal) or hung: rerun every unfinished case alone to name the culprit
        for c in cases:
            if c[0] in verdicts:
                continue
            v, e = _run_batch([c], tmp_path, ONE_TIMEOUT)
            if c[0] in v:
                verdicts[c[0]] = v[c[0]]
            else:
                problems.append(f"{c[1]} case {c[0]} ({c[2]}): the reader's process ended with {e}")
    for c in cases:
        v = verdicts.get(c[0], "")
        if v.startswith("BAD"):
            problems.append(f"{c[1]} case {c[0]} ({c[2]}): {v}")
    assert not problems, f"{len(problems)} of {len(cases)} cases failed:\n" + "\n".join(problems[:30])
    tally: dict[str, int] = {}
    for v in verdicts.values():
        tally[v.split(" ")[0]] = tally.get(v.split(" ")[0], 0) + 1
    return tally


def test_short_c3d_copy_is_the_real_file_cut(data_dir, tmp_path):
    pytest.importorskip("ezc3d")
    from mocap_graph.io import read_c3d

    for src in _real_files(data_dir)["c3d"]:
        p = tmp_path / src.name
        p.write_bytes(_short_c3d(src.read_bytes()))
        full, short = read_c3d(src), read_c3d(p)
        assert short.n_frames == 20 and short.labels == full.labels
        np.testing.assert_array_equal(short.Y, full.Y[:20])


@pytest.mark.parametrize("kinds, seed", [(("c3d",), 11), (("trc",), 12), (("mot",), 13),
                                         (("osim", "markerset"), 14), (("tsv", "csv", "stoq"), 15)])
def test_fuzz_readers_end_with_result_or_library_error(data_dir, tmp_path, kinds, seed):
    pytest.importorskip("ezc3d")
    tally = _fuzz(data_dir, tmp_path, kinds, seed)
    # the mutations are not all trivially rejected, nor all accepted: both paths are exercised
    assert tally.get("OK", 0) > 0 and tally.get("MG", 0) > 0, tally
