"""The restricted unpickler of zod_sam_dataset.safe_pickle and the Iseauto LiDAR reader on hostile pickles:
plain numpy records in; code, object arrays, oversized or inconsistent arrays out, as a recorded skip of the
frame's LiDAR (issue 18). The hostile corpus is tests/hostile/pickles/payloads.py."""

from __future__ import annotations

import io
import json
import os
import pickle
import runpy
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from zod_sam_dataset.errors import ZodSamError
from zod_sam_dataset.safe_pickle import RestrictedUnpickler, UnsafePickleError, load_pickle, loads_pickle
from zod_sam_dataset.sources.frame import FrameError
from zod_sam_dataset.sources.iseauto import IseautoSource, frame_path, lidar_in_image
from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

PICKLES = Path(__file__).parent / "hostile" / "pickles"
PAYLOADS = runpy.run_path(str(PICKLES / "payloads.py"))
HOSTILE = PAYLOADS["hostile_pickles"]()

#: Every global the unpickler resolves. Adding one (``builtins.getattr`` reaches ``os.system``: see
#: test_getattr_chain_reaches_os_system_once_allowed) must be a deliberate change of this list.
ALLOWED_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "bytes"),
    ("__builtin__", "set"),
    ("__builtin__", "frozenset"),
    ("__builtin__", "bytes"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
}


class _Payload:
    """Unpickling this runs ``os.system`` with a command that writes a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _record(rng):
    return {
        "3d_points": rng.normal(size=(50, 3)).astype(np.float32),
        "camera_coordinates": rng.integers(0, 2824, size=(50, 3)).astype(np.uint16),
        "big_endian": np.arange(6, dtype=">f8").reshape(2, 3),
        "fortran": np.asfortranarray(rng.integers(0, 9, size=(3, 4)).astype(np.int32)),
        "zero_d": np.array(7, dtype=np.int64),
        "empty": np.zeros((0, 3), np.float32),
        "flags": np.array([True, False]),
        "complex": np.array([1 + 2j], np.complex64),
        "text": np.array(["ab", "c"]),
        "raw": np.array([b"xyz", b""]),
        "scalars": [np.float64(1.5), np.int16(-3), np.True_, np.str_("é"), np.bytes_(b""), np.float32("nan")],
        "meta": [1, 2.5, "x", None, True, (3, b"raw", b""), {4, 5}, frozenset({6}), 10**30],
    }


def _same(a, b) -> bool:
    """Deep equality that compares arrays by dtype, shape, memory order and bytes, and NaN as equal."""
    if isinstance(a, np.ndarray):
        return type(b) is np.ndarray and a.dtype == b.dtype and a.shape == b.shape and a.flags.f_contiguous == b.flags.f_contiguous and a.tobytes() == b.tobytes()
    if isinstance(a, np.generic):
        return type(a) is type(b) and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_numpy_dicts_load_as_pickle_loads_them_at_every_protocol(tmp_path, protocol):
    path = tmp_path / "frame.pkl"
    path.write_bytes(pickle.dumps(_record(np.random.default_rng(protocol)), protocol=protocol))
    loaded, expected = load_pickle(path), pickle.loads(path.read_bytes())
    assert _same(expected, loaded)
    assert loaded["fortran"].flags.f_contiguous and loaded["3d_points"].dtype == np.float32
    if protocol == 5:  # _frombuffer keeps the byte order; below 5 numpy's own setstate makes it native
        assert loaded["big_endian"].dtype == np.dtype(">f8")


def test_numpy1_module_names_are_accepted():
    """Pickles written under numpy 1 name ``numpy.core.multiarray``; they load under numpy 2 too."""
    array = np.arange(6, dtype=np.int16).reshape(2, 3)
    text = pickle.dumps(array, protocol=2).replace(b"numpy._core", b"numpy.core")  # GLOBAL: newline-ended names
    framed = pickle.dumps(array, protocol=5)  # SHORT_BINUNICODE names, in a FRAME of a given length
    framed = framed[:3] + (int.from_bytes(framed[3:11], "little") - 1).to_bytes(8, "little") + framed[11:]
    framed = framed.replace(b"\x8c\x13numpy._core.numeric", b"\x8c\x12numpy.core.numeric")
    for data in (text, framed):
        assert b"numpy.core" in data
        np.testing.assert_array_equal(loads_pickle(data), array)


def test_the_allowed_globals_are_exactly_these():
    unpickler = RestrictedUnpickler(io.BytesIO(b""))
    assert set(unpickler.allowed) == ALLOWED_GLOBALS
    for module, name in ALLOWED_GLOBALS:
        assert unpickler.find_class(module, name) is unpickler.allowed[(module, name)]
    for module, name in [("builtins", "getattr"), ("builtins", "eval"), ("numpy", "frombuffer"), ("numpy._core.multiarray", "_reconstruct.__globals__"), ("os", "system")]:
        with pytest.raises(UnsafePickleError, match="refused global"):
            unpickler.find_class(module, name)


def test_getattr_chain_reaches_os_system_once_allowed(tmp_path):
    """The reason for pinning the list: with ``builtins.getattr`` added, ``getattr(_codecs.encode,
    '__globals__')`` walks from the unpickler's own module to ``os.system``."""
    marker = tmp_path / "pwned"
    data = pickle.dumps(PAYLOADS["getattr_chain"](f"touch {marker}"), protocol=4)

    class WithGetattr(RestrictedUnpickler):
        def __init__(self, file):
            super().__init__(file)
            self.allowed[("builtins", "getattr")] = getattr

    assert WithGetattr(io.BytesIO(data)).load() == 0 and marker.exists()
    marker.unlink()
    with pytest.raises(UnsafePickleError, match=r"^chain\.pkl: refused global builtins\.getattr"):
        loads_pickle(data, "chain.pkl")
    assert not marker.exists()


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_reduce_payload_does_not_run(tmp_path, protocol):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"3d_points": _Payload(marker)}, protocol=protocol))
    # the payload is real: plain pickle runs it
    pickle.loads(path.read_bytes())
    assert marker.exists()
    marker.unlink()
    with pytest.raises(UnsafePickleError, match=r"evil\.pkl: refused global (posix|os)\.system"):
        load_pickle(path)
    assert not marker.exists()


def test_object_array_payload_is_real_memory_corruption():
    """The issue's payload, loaded by plain pickle, dereferences the file's bytes as pointers: the process dies."""
    script = (
        "import pickle, runpy, sys; data = runpy.run_path(sys.argv[1])['hostile_pickles']()['object_array_reduce'][0];"
        "print(pickle.loads(data)['3d_points'])"
    )
    result = subprocess.run([sys.executable, "-c", script, str(PICKLES / "payloads.py")], capture_output=True, timeout=120)
    assert result.returncode < 0  # killed by a signal (SIGSEGV)


def test_hostile_corpus_is_refused_with_its_reason():
    """Each case of tests/hostile/pickles/payloads.py, in a child process (a crash fails this test, not the run)."""
    result = subprocess.run([sys.executable, str(PICKLES / "fuzz.py"), "corpus"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"exit {result.returncode} (negative: killed by a signal)\n{result.stderr[-3000:]}"
    outcomes = json.loads(result.stdout)
    assert set(outcomes) == set(HOSTILE)
    for name, (_, reason) in HOSTILE.items():
        assert outcomes[name].startswith((f"{name}.pkl: ", f"frame {name} ({name}.pkl): ")) and reason in outcomes[name], name
        assert "\n" not in outcomes[name] and len(outcomes[name]) <= 300


@pytest.mark.parametrize(
    "value",
    [
        np.array([1, "a"], dtype=object),  # object arrays could carry anything
        np.zeros(3, dtype=[("a", "<i4"), ("b", "<f8")]),  # structured: field offsets are the file's
        np.zeros(2, dtype="datetime64[s]"),
        np.zeros(2, dtype=np.dtypes.StringDType()),  # numpy 2's variable-width strings
        np.ma.masked_array([1, 2], mask=[0, 1]),  # ndarray subclass
        {"f": print},
        {"r": range(3)},
        {"c": 1j},
    ],
)
def test_anything_else_is_refused_naming_the_file(value):
    with pytest.raises(UnsafePickleError, match="^frame.pkl: refused") as error:
        loads_pickle(pickle.dumps(value, protocol=2), "frame.pkl")
    assert isinstance(error.value, ZodSamError)


def test_codecs_encode_only_latin1():
    data = pickle.dumps(b"\x00\xff", protocol=2).replace(b"latin1", b"rot13\x00")
    assert b"_codecs" in data
    with pytest.raises(UnsafePickleError, match="only str to latin1"):
        loads_pickle(data, "x.pkl")


@pytest.mark.parametrize("data", [b"", b"not a pickle", pickle.dumps({"a": np.zeros(100)})[:-20], b"\x80\x05\x96\xff\xff\xff\xff\xff\xff\x00\x00."])
def test_truncated_or_garbage_is_a_clear_error(data):
    with pytest.raises(UnsafePickleError, match="bad.pkl: not a readable pickle"):
        loads_pickle(data, "bad.pkl")


def test_array_bytes_are_capped_per_file_before_allocation():
    two = pickle.dumps([np.zeros(75), np.zeros(75)], protocol=2)  # 600 bytes each
    assert len(loads_pickle(two, max_array_bytes=1200)) == 2
    with pytest.raises(UnsafePickleError, match=r"x\.pkl: refused array of shape \(75,\) float64 \(600 bytes\): .* 1000 bytes in all, 400 are left"):
        loads_pickle(two, "x.pkl", max_array_bytes=1000)


def test_file_size_and_kind_are_checked_before_reading(tmp_path):
    path = tmp_path / "big.pkl"
    path.write_bytes(pickle.dumps(np.zeros(1000), protocol=5))
    assert load_pickle(path, max_bytes=9000).shape == (1000,)
    with pytest.raises(UnsafePickleError, match=r"^big\.pkl: 8\d\d\d bytes, above the cap"):
        load_pickle(path, origin="big.pkl", max_bytes=8000)
    fifo = tmp_path / "fifo.pkl"
    os.mkfifo(fifo)
    with pytest.raises(UnsafePickleError, match="not a regular file"):  # and no wait for a writer
        load_pickle(fifo)
    with pytest.raises(UnsafePickleError, match="not a regular file"):
        load_pickle(tmp_path)


@pytest.mark.parametrize(
    ("points", "pixels", "message"),
    [
        (np.array([["1", "2", "3"]]), np.zeros((1, 3), np.uint16), "'3d_points' must be a numpy array of numbers, got dtype <U1"),
        ([[1.0, 2.0, 3.0]], np.zeros((1, 3), np.uint16), "got list"),
        (np.zeros((1, 3), bool), np.zeros((1, 3), np.uint16), "got dtype bool"),
        (np.zeros((1, 3), np.float32), np.zeros((1, 3), np.complex64), "'camera_coordinates' must be a numpy array of numbers, got dtype complex64"),
        (np.zeros((2, 3), np.float32), np.zeros((1, 3), np.uint16), r"must both be \(N, 3\), got \(2, 3\) and \(1, 3\)"),
    ],
)
def test_lidar_record_of_other_values_is_a_frame_error(points, pixels, message):
    with pytest.raises(FrameError, match=message):
        lidar_in_image({"3d_points": points, "camera_coordinates": pixels}, (10, 10), "f", "p.pkl")


def test_out_of_range_points_are_dropped_quietly():
    xyz = np.array([[1e300, 0, 0], [5, 1, 1], [np.nan, 0, 0], [7, 0, 0]])
    pixels = np.array([[1, 10, 10], [1, 20, 20], [1, 30, 30], [1, np.inf, 5]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got_xyz, got_uv = lidar_in_image({"3d_points": xyz, "camera_coordinates": pixels}, (4240, 2824), "f", "p.pkl")
    np.testing.assert_array_equal(got_xyz, [[5, 1, 1]])
    np.testing.assert_array_equal(got_uv, [[20, 20]])


# --- the build, through the CLI ------------------------------------------------------------------

#: ``python -m zod_sam_dataset.cli ARGS`` that also writes the process's peak resident memory (VmHWM, kB) to
#: the file named first: getrusage's maxrss would include the test process's own, inherited through fork and exec.
_CLI_WITH_PEAK = """
import atexit, runpy, sys
peak_file = sys.argv.pop(1)
atexit.register(lambda: open(peak_file, "w").write(next(l for l in open("/proc/self/status") if l.startswith("VmHWM"))))
runpy.run_module("zod_sam_dataset.cli", run_name="__main__", alter_sys=True)
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="peak memory is read from /proc (Linux)")
def test_build_records_each_hostile_pickle_as_empty_lidar(tmp_path):
    """``zod-sam build iseauto`` on a tree whose pickles are the hostile corpus: exit 0, every frame built
    with empty LiDAR columns and a note naming the file and the reason, no traceback, small peak memory."""
    root = tmp_path / "tree"
    ids = write_synthetic_iseauto(root, frames=len(HOSTILE) + 1, seed=2, image_size=(64, 48))
    intact, hostile = ids[0], dict(zip(ids[1:], HOSTILE))
    for frame_id, name in hostile.items():
        (root / frame_path(frame_id, "pkl")).write_bytes(HOSTILE[name][0])
    config = tmp_path / "config.yaml"
    config.write_text("geometry: {output_short_side: 48, square_size: 32}\n")
    out = tmp_path / "out"
    argv = ["build", "iseauto", str(out), "--iseauto-root", str(root), "--frames", "all", "--predictor", "box", "--geometry", "frames-384", "--config", str(config)]
    peak_file = tmp_path / "peak"
    result = subprocess.run([sys.executable, "-c", _CLI_WITH_PEAK, str(peak_file), *argv], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr
    peak_mb = int(peak_file.read_text().split()[1]) / 1024
    assert peak_mb < 1024, f"peak RSS {peak_mb:.0f} MB"  # the huge_shape pickle alone declares 12 GB
    report = json.loads((out / "build_report.json").read_text())
    assert report["built"] == len(ids) and report["skipped"] == []
    assert set(report["notes"]) == set(hostile)
    for frame_id, name in hostile.items():
        (note,) = report["notes"][frame_id]
        assert note.startswith(f"LiDAR columns empty: {frame_path(frame_id, 'pkl')}: ") and HOSTILE[name][1] in note, (name, note)
    table = pa.concat_tables(pq.read_table(p) for p in sorted((out / "data" / "frames-32").glob("*.parquet")))
    empty = dict(zip(table.column("frame_id").to_pylist(), table.column("lidar_points").is_null().to_pylist()))
    assert empty == {intact: False, **dict.fromkeys(hostile, True)}
    # the frames read the same through the source: LiDAR None with the reason, the rest of the frame intact
    frame = IseautoSource(root).read(next(iter(hostile)))
    assert frame.lidar_xyz is None and frame.annotation.shape == (48, 64) and frame_path(frame.frame_id, "pkl") not in frame.input_files
