"""The ``folder`` dataset: its layout read by hand-written files (planar and SE(3) poses, odometry forms,
derived odometry, problems with file and line), and the export round trip — a supported dataset written with
``bench datasets export`` and read back through ``folder`` gives the same frames (pixels, timestamps, poses,
odometry, intrinsics: bit for bit) and, for the synthetic world, the same run."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import run_bench
from tests.datasets.fixtures import (
    write_4seasons,
    write_cold,
    write_robotcar_sdk,
    write_robotcar_traversal,
)
from tests.faults.conftest import SMALL
from topobench.datasets.folder import FolderDataset, planar_from_se3, write_folder
from topobench.harness.errors import UserError


def assert_same_frames(a, b) -> None:
    """Two datasets' map and query sequences agree exactly: names, conditions, intrinsics, and per frame the
    timestamp, pose, odometry and decoded pixels; and the settings a run reads."""
    assert tuple(a.tolerances) == tuple(b.tolerances) and a.query_stride == b.query_stride
    assert tuple(a.motion_noise) == tuple(b.motion_noise)
    for sa, sb in ((a.map_sequences(), b.map_sequences()), (a.query_sequences(), b.query_sequences())):
        assert [s.name for s in sa] == [s.name for s in sb]
        for x, y in zip(sa, sb, strict=True):
            assert x.condition == y.condition and len(x) == len(y) > 0, (x.name, len(x), len(y))
            assert (x.intrinsics is None) == (y.intrinsics is None)
            if x.intrinsics is not None:
                assert np.array_equal(x.intrinsics, y.intrinsics)
            for f, g in zip(x.frames, y.frames, strict=True):
                assert f.index == g.index and f.timestamp == g.timestamp
                assert np.array_equal(f.pose, g.pose) and np.array_equal(f.odometry, g.odometry)
                assert np.array_equal(f.load_image(), g.load_image())


def _export(tmp_path, *args) -> Path:
    out = tmp_path / "exported"
    proc = run_bench("datasets", "export", *args, "--to", "folder", out)
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout
    return out


# ------------------------------------------------------------------------------ round trips of the fixtures
def test_cold_round_trip_is_exact(tmp_path):
    from topobench.datasets.cold import ColdDataset

    root = tmp_path / "cold"
    write_cold(root)
    out = _export(tmp_path, "--dataset", "cold-aliasing", "--data-root", root)
    assert_same_frames(ColdDataset(str(root), split="aliasing"), FolderDataset(str(out)))


def test_4seasons_round_trip_is_exact(tmp_path):
    from topobench.datasets.fourseasons import FourSeasonsDataset

    root = tmp_path / "4s"
    root.mkdir()
    write_4seasons(root)
    sets = ["--set", "dataset.map_recordings=1", "--set", "dataset.query_recordings=3"]
    out = _export(tmp_path, "--dataset", "4seasons", "--data-root", root, *sets)
    assert_same_frames(FourSeasonsDataset(str(root), map_recordings="1", query_recordings="3"), FolderDataset(str(out)))
    assert "tolerances = [5.0, 10.0]" in (out / "dataset.toml").read_text()


def test_robotcar_round_trip_is_exact_in_decoded_pixels(tmp_path):
    """RobotCar's images are raw Bayer PNGs that its adapter demosaics: the export writes the decoded pixels as
    PNG (lossless), so the folder dataset reads the same pixels without the adapter; the query stride of 10
    travels in dataset.toml."""
    from topobench.datasets.robotcar import RobotCarDataset

    a, b = "2015-03-03-11-31-36", "2015-08-12-15-04-18"
    write_robotcar_sdk(tmp_path)
    write_robotcar_traversal(tmp_path, a, n=25)
    write_robotcar_traversal(tmp_path, b, n=25, t0=1439391858000000, rtk=False)
    out = _export(tmp_path, "--dataset", "robotcar", "--data-root", tmp_path, "--set", f"dataset.map_sequences={a}",
                  "--set", f"dataset.query_sequences={b}")
    rc = RobotCarDataset(str(tmp_path), map_sequences=a, query_sequences=b)
    assert_same_frames(rc, FolderDataset(str(out)))
    assert FolderDataset(str(out)).query_stride == 10


# ----------------------------------------------------------------------- the synthetic world, frames and run
@pytest.fixture(scope="module")
def synthetic_export(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("folder") / "syn"
    proc = run_bench("datasets", "export", "--dataset", "synthetic-indoor", "--to", "folder", out, *SMALL, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    return out


def test_synthetic_round_trip_gives_the_same_frames(synthetic_export):
    from topobench.datasets.synthetic.dataset import SyntheticDataset

    assert_same_frames(SyntheticDataset(route_fraction=0.12, width=64, height=48), FolderDataset(str(synthetic_export)))


def assert_same_runs(tmp_path, native: dict, folder_root: Path, methods: str = "vpr-ff3d,ours") -> None:
    """The same grid (``methods``, seed 0, one worker) on the native adapter and on its export: per method and
    query, identical metrics and identical per-frame estimates, ground truth and errors."""
    import topobench

    common = {"method": methods, "seeds": "0", "workers": 1, "quiet": True, "query": native.pop("query", "")}
    a = topobench.run_grid(out=str(tmp_path / "native"), **native, **common)
    b = topobench.run_grid(dataset="folder", data_root=str(folder_root), out=str(tmp_path / "folder"), **common)
    assert not a.failed and not b.failed, (a.failed, b.failed)
    key = lambda r: (r.run["method"], r.run["query"])  # noqa: E731
    ra, rb = sorted(a.results, key=key), sorted(b.results, key=key)
    assert [key(r) for r in ra] == [key(r) for r in rb] and ra
    for x, y in zip(ra, rb, strict=True):
        assert x.metrics == y.metrics, key(x)
        cols = [c for c in x.frames.columns if c.startswith(("est_", "gt_", "e_"))]
        assert cols and x.frames[cols].equals(y.frames[cols]), key(x)


def test_synthetic_round_trip_gives_the_same_run(synthetic_export, tmp_path):
    assert_same_runs(tmp_path, {"dataset": "synthetic-indoor", "query": "night", "sets": list(SMALL[1::2])},
                     synthetic_export)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["cold", "4seasons", "robotcar"])
def test_fixture_round_trips_give_the_same_runs(tmp_path, fmt):
    """The COLD, 4Seasons and RobotCar format fixtures: ours and vpr-ff3d give the same results read natively
    and read back from their export (RobotCar's through the decoded pixels, with its query stride). vpr-ff3d's
    native RobotCar map holds the demosaiced pixels as PNGs (ImageMap), as the export does."""
    root = tmp_path / "data"
    root.mkdir()
    if fmt == "cold":
        write_cold(root)
        native, sets = {"dataset": "cold-aliasing", "data_root": str(root)}, []
    elif fmt == "4seasons":
        write_4seasons(root)
        sets = ["dataset.map_recordings=1", "dataset.query_recordings=3"]
        native = {"dataset": "4seasons", "data_root": str(root), "sets": sets}
    else:
        a, b = "2015-03-03-11-31-36", "2015-08-12-15-04-18"
        write_robotcar_sdk(root)
        write_robotcar_traversal(root, a, n=25)
        write_robotcar_traversal(root, b, n=25, t0=1439391858000000, rtk=False)
        sets = [f"dataset.map_sequences={a}", f"dataset.query_sequences={b}"]
        native = {"dataset": "robotcar", "data_root": str(root), "sets": sets}
    flags = [x for s in sets for x in ("--set", s)]
    out = _export(tmp_path, "--dataset", native["dataset"], "--data-root", root, *flags)
    assert_same_runs(tmp_path, native, out, "vpr-ff3d,ours")


# ------------------------------------------------------------------------------------------- the layout itself
def _seq(root: Path, name: str, rows: list[str], header: str = "image,timestamp,x,y,yaw", n_images: int = 4) -> Path:
    d = root / name
    (d / "images").mkdir(parents=True)
    for k in range(n_images):
        cv2.imwrite(str(d / "images" / f"{k}.png"), np.full((12, 16, 3), 40 * k, np.uint8))
    (d / "poses.csv").write_text("\n".join([header, *rows]) + "\n")
    return d


def _toml(root: Path, extra: str = "") -> None:
    (root / "dataset.toml").write_text('map = ["m"]\nquery = ["q"]\n' + extra)


def test_planar_poses_and_derived_odometry_with_documented_noise(tmp_path):
    """Without odometry.csv the odometry is the ground-truth increments plus N(0, σ²); σ = 0 gives them
    exactly, and the check says how it was derived."""
    quarter = repr(np.pi / 2)
    rows = ["0.png,0.0,0,0,0", "1.png,1.0,1,0,0", f"2.png,2.0,1,1,{quarter}", f"3.png,3.0,1,2,{quarter}"]
    _seq(tmp_path, "m", rows)
    _seq(tmp_path, "q", rows)
    _toml(tmp_path, "[odometry]\nnoise = [0.0, 0.0, 0.0]\n")
    ds = FolderDataset(str(tmp_path))
    q = ds.query_sequences()[0]
    # hand-worked increments: (1, 0, 0); then (0, 1) in the frame at yaw 0 with a quarter turn; then 1 forward
    np.testing.assert_allclose([f.odometry for f in q.frames],
                               [[0, 0, 0], [1, 0, 0], [0, 1, np.pi / 2], [1, 0, 0]], atol=1e-12)
    assert any("no odometry.csv" in n and "σ = (0, 0, 0)" in n for n in ds.notes)
    _toml(tmp_path, "[odometry]\nnoise = [0.1, 0.1, 0.01]\nseed = 3\n")
    noisy = FolderDataset(str(tmp_path)).query_sequences()[0]
    d = np.array([f.odometry for f in noisy.frames]) - np.array([f.odometry for f in q.frames])
    assert np.all(d[0] == 0) and np.all(np.abs(d[1:]) > 0) and np.all(np.abs(d[1:, :2]) < 0.5)
    again = FolderDataset(str(tmp_path)).query_sequences()[0]
    assert np.array_equal([f.odometry for f in again.frames], [f.odometry for f in noisy.frames])  # seeded


def test_se3_poses_are_projected_as_the_4seasons_adapter_does(tmp_path):
    from scipy.spatial.transform import Rotation

    from topobench.datasets.fourseasons import planar_from_camera

    R_cam = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axis along world x
    yaw = 0.7
    R = Rotation.from_euler("z", yaw).as_matrix() @ R_cam
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [2.0, -1.0, 0.3]
    q = Rotation.from_matrix(R).as_quat()
    np.testing.assert_allclose(planar_from_se3(q, T[:3, 3]), planar_from_camera(T[None])[0:1], atol=1e-12)
    np.testing.assert_allclose(planar_from_se3(q, T[:3, 3])[0], [2.0, -1.0, yaw], atol=1e-12)
    body = Rotation.from_euler("z", yaw).as_quat()
    np.testing.assert_allclose(planar_from_se3(body, [0, 0, 0], "body")[0], [0, 0, yaw], atol=1e-12)


def test_odometry_csv_increments_and_poses(tmp_path):
    rows = ["0.png,0.0,0,0,0", "1.png,1.0,1,0,0", "2.png,2.0,2,0,0", "3.png,3.0,3,0,0"]
    m = _seq(tmp_path, "m", rows)
    q = _seq(tmp_path, "q", rows)
    _toml(tmp_path)
    (q / "odometry.csv").write_text("timestamp,dx,dy,dyaw\n0.0,0,0,0\n1.0,0.9,0,0\n2.0,1.1,0,0\n3.0,1,0,0.5\n")
    samples = "".join(f"{t},5,{5 + t},0\n" for t in (0.0, 0.75, 1.5, 2.25, 3.0))   # in the odometry's frame
    (m / "odometry.csv").write_text("timestamp,x,y,yaw\n" + samples)
    ds = FolderDataset(str(tmp_path))
    assert [list(f.odometry) for f in ds.query_sequences()[0].frames] == [[0, 0, 0], [0.9, 0, 0], [1.1, 0, 0],
                                                                          [1, 0, 0.5]]
    np.testing.assert_allclose([f.odometry for f in ds.map_sequences()[0].frames][1:], [[0, 1, 0]] * 3, atol=1e-12)


def test_every_problem_is_named_with_file_and_line_at_once(tmp_path):
    """Missing images, NaN poses, a duplicated and a going-back timestamp, a row that is not numbers, and an
    image of another size: one check reports them all, each with poses.csv's line numbers."""
    rows = ["0.png,0.0,0,0,0", "missing.png,1.0,1,0,0", "1.png,2.0,nan,0,0", "2.png,2.0,2,0,0", "2.png,2.0,2,0,0",
            "3.png,1.5,3,0,0", "3.png,x,3,0,0", "3.png,4.0,4,0,0"]
    _seq(tmp_path, "m", rows)
    q = _seq(tmp_path, "q", ["0.png,0.0,0,0,0"])
    cv2.imwrite(str(q / "images" / "0.png"), np.zeros((10, 10, 3), np.uint8))
    _toml(tmp_path, "[images]\nwidth = 16\nheight = 12\n")
    proc = run_bench("datasets", "check", "--dataset", "folder", "--data-root", tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "rows whose image is missing (e.g. poses.csv line 3)" in out
    assert "NaN or infinite pose or timestamp (e.g. poses.csv line 4)" in out
    assert "duplicated or non-monotonic timestamp (e.g. poses.csv line 6, 7)" in out
    assert "rows that are not numbers (e.g. poses.csv line 8)" in out
    assert "q: 1 image(s) not 16×12" in out and "q: query with 1 frame(s)" in out
    assert "problems: 6" in out, out


def test_bad_dataset_toml_is_one_line_with_file_and_key(tmp_path):
    _seq(tmp_path, "m", ["0.png,0.0,0,0,0", "1.png,1.0,1,0,0"])
    (tmp_path / "dataset.toml").write_text('map = ["m"]\n[evaluation]\ntolerance = [1, 2]\n')
    with pytest.raises(UserError, match=r"dataset.toml: unknown key evaluation.tolerance; did you mean 'tolerances'"):
        FolderDataset(str(tmp_path)).map_sequences()
    (tmp_path / "dataset.toml").write_text('map = ["m"]\n[evaluation]\nquery_stride = "2"\n')
    proc = run_bench("datasets", "check", "--dataset", "folder", "--data-root", tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "dataset.toml: evaluation.query_stride = '2': expected an integer" in proc.stdout


def test_init_writes_a_template_that_reads_back(tmp_path):
    proc = run_bench("datasets", "init", tmp_path / "mine")
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "mine" / "dataset.toml").read_text()
    assert "poses.csv" in text and "query_stride" in text
    ds = FolderDataset(str(tmp_path / "mine"))
    assert ds.map_names == ["map1", "map2"] and ds.query_names == ["query1"]
    assert ds.tolerances == (0.5, 5.0) and ds.spec.odometry_noise == (0.025, 0.010, 0.015)
    again = run_bench("datasets", "init", tmp_path / "mine")
    assert again.returncode == 2 and "exists; not replaced" in again.stderr


def test_export_refuses_a_non_empty_directory(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        write_folder(None, tmp_path / "x")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------- conformance check
def test_folder_passes_check_dataset(synthetic_export, tmp_path):
    from topobench.testing import check_dataset

    check_dataset(FolderDataset(str(synthetic_export)), images="all")
    root = tmp_path / "cold"
    write_cold(root)
    check_dataset(FolderDataset(str(_export(tmp_path, "--dataset", "cold-aliasing", "--data-root", root))))


def test_check_dataset_says_what_is_wrong(tmp_path):
    from topobench.harness.specs import Dataset, Frame, Sequence
    from topobench.testing import check_dataset

    img = tmp_path / "a.png"
    cv2.imwrite(str(img), np.zeros((8, 8, 3), np.uint8))

    class Tiny(Dataset):
        name = "tiny"

        def __init__(self, yaws, times, n_query=2):
            z = np.zeros(3)
            self.m = Sequence("m", [Frame(k, t, img, np.array([k, 0.0, y]), z) for k, (t, y) in
                                    enumerate(zip(times, yaws, strict=True))])
            self.q = Sequence("q", self.m.frames[:n_query])

        def map_sequences(self):
            return [self.m]

        def query_sequences(self):
            return [self.q]

    check_dataset(Tiny([0.0, 1.0, 3.0], [0.0, 1.0, 2.0]), images="all")
    with pytest.raises(AssertionError, match=r"map sequence 'm', frame 2: yaw 4.0 not wrapped"):
        check_dataset(Tiny([0.0, 1.0, 4.0], [0.0, 1.0, 2.0]))
    with pytest.raises(AssertionError, match=r"frame 1: timestamp 0.0 does not increase"):
        check_dataset(Tiny([0.0, 1.0, 3.0], [0.0, 0.0, 2.0]))
    with pytest.raises(AssertionError, match=r"query 'q' has 1 frame\(s\)"):
        check_dataset(Tiny([0.0, 1.0, 3.0], [0.0, 1.0, 2.0], n_query=1))


def test_folder_wraps_a_yaw_given_outside_pi(tmp_path):
    _seq(tmp_path, "m", ["0.png,0.0,0,0,0", f"1.png,1.0,1,0,{repr(1.5 * np.pi)}"])
    (tmp_path / "dataset.toml").write_text('map = ["m"]\n')
    assert FolderDataset(str(tmp_path)).map_sequences()[0].frames[1].pose[2] == pytest.approx(-0.5 * np.pi)


def test_what_stops_loading_is_listed_for_every_sequence_at_once(tmp_path):
    """Three sequences, three different blocking problems: one check names all of them, then exits 2."""
    _seq(tmp_path, "m", ["0.png,0.0,0,0,0", "1.png,1.0,1,0,0"], header="image,timestamp,x,y")
    q = _seq(tmp_path, "q", ["0.png,0.0,0,0,0", "1.png,1.0,1,0,0"])
    (q / "odometry.csv").write_text("timestamp,forward\n0.0,1\n")
    (tmp_path / "dataset.toml").write_text('map = ["m", "gone"]\nquery = ["q"]\n')
    proc = run_bench("datasets", "check", "--dataset", "folder", "--data-root", tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "cannot be loaded; problems: 3" in proc.stdout, proc.stdout
    poses = tmp_path / "m" / "poses.csv"
    assert f"{poses}:1: header needs timestamp and x,y,yaw or qx,qy,qz,qw,tx,ty,tz" in proc.stdout
    assert f"gone: no sequence folder {tmp_path / 'gone'}" in proc.stdout
    assert f"{q / 'odometry.csv'}:1: header needs timestamp and dx,dy,dyaw or x,y,yaw" in proc.stdout
