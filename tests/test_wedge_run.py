"""Wedges that run: a 2x2 wedge of the can through the local pool and through Ray (a local instance, and a cluster
started with ``ray start --head`` joined with ``--address auto``), reruns that run nothing, an interrupted wedge
that a rerun completes, and a variant that goes unstable. Every wedge runs in a subprocess: this test process has
Taichi initialised, and Ray must not start from it."""

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import crushfx
from crushfx.wedge import report

# one worker runs this module under pytest-xdist (make test): its module-scoped fixture is made once
pytestmark = pytest.mark.xdist_group("wedge")

ROOT = Path(__file__).resolve().parent.parent
CAN = ROOT / "configs" / "can_crush.toml"
SMALL = ["--frames", "4", "--set", "render.width=96", "--set", "render.height=64", "--no-progress"]
PARAMS = ["--param", "springs.stiffness=[40, 80]", "--param", "plasticity.yield_strain=0.01:0.03:2"]
RAY = str(Path(sys.executable).with_name("ray"))


def wedge(out: Path, *extra: str, params=PARAMS, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "crushfx.wedge", str(CAN), *params, "--out", str(out), *SMALL, *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def read_csv(out: Path) -> list[dict]:
    with open(out / "wedge.csv", newline="") as f:
        return list(csv.DictReader(f))


def folders(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if re.fullmatch(r"[0-9a-f]{12}", p.name))


def check_complete_wedge(out: Path) -> list[dict]:
    rows = read_csv(out)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    assert folders(out) == sorted(r["id"] for r in rows)
    assert {(float(r["springs.stiffness"]), float(r["plasticity.yield_strain"])) for r in rows} == \
        {(40.0, 0.01), (40.0, 0.03), (80.0, 0.01), (80.0, 0.03)}
    for r in rows:
        folder = out / r["id"]
        cfg = crushfx.load_config(folder / "scene.toml")
        assert (cfg.springs.stiffness, cfg.plasticity.yield_strain) == \
            (float(r["springs.stiffness"]), float(r["plasticity.yield_strain"]))
        assert (cfg.render.width, cfg.render.height) == (96, 64)
        m = json.loads((folder / "metrics.json").read_text())
        assert m["exit_code"] == 0 and m["finite"] is True and m["frames"] == 4
        substeps = m["steps"] // 3  # 4 frames rendered: 3 frames stepped (xpbd's dt "auto" chooses the substeps)
        assert m["steps"] == 3 * substeps and substeps >= cfg.solver.substeps
        assert m["axis"] == [0.0, -1.0, 0.0]  # the press's normal
        assert 0 < m["crushed_height"] <= m["initial_height"] and m["final_height"] >= m["crushed_height"]
        assert m["springback"] == pytest.approx((m["final_height"] - m["crushed_height"]) / m["crushed_height"])
        assert m["yielded_springs"] > 0 and m["max_strain"] > 0 and m["wall_seconds"] > 0
        assert m["self_intersections"] == 0  # three frames of a can that the press has barely touched
        assert (folder / "video.mp4").stat().st_size > 0 and (folder / "last_frame.png").is_file()
    heights = {json.loads((out / r["id"] / "metrics.json").read_text())["initial_height"] for r in rows}
    assert len(heights) == 1  # the same can in every variant
    by = {(float(r["springs.stiffness"]), float(r["plasticity.yield_strain"])): r for r in rows}
    assert int(by[40.0, 0.01]["yielded_springs"]) > int(by[40.0, 0.03]["yielded_springs"])  # lower yield: more yield
    sheet = np.asarray(Image.open(out / "contact_sheet.png").convert("RGB")).astype(int)
    layout = report.sheet_layout(4, 3, 96 / 64)  # two parameters and the id under each tile
    assert sheet.shape == (layout.size[1], layout.size[0], 3) and (layout.cols, layout.rows) == (2, 2)
    for i in range(4):
        left, top, right, bottom = layout.tile_box(i)
        assert sheet[top:bottom, left:right].std() > 10  # a picture of the can
        band = sheet[bottom:bottom + layout.label_h, left:right]
        assert (np.abs(band - report.BACKGROUND).max(axis=2) > 60).sum() > 50  # its label
    assert (out / "plots" / "crushed_height_vs_springs.stiffness.png").is_file()
    assert (out / "plots" / "yielded_springs_vs_plasticity.yield_strain.png").is_file()
    return rows


@pytest.fixture(scope="module")
def local_wedge(tmp_path_factory):
    out = tmp_path_factory.mktemp("wedge") / "local"
    done = wedge(out, "--workers", "2")
    assert done.returncode == 0, done.stderr
    return out, done


def test_local_2x2_wedge(local_wedge):
    out, done = local_wedge
    check_complete_wedge(out)
    assert "4 to run, 0 already complete" in done.stderr and "local: 2 worker processes" in done.stderr


def test_rerun_runs_nothing(local_wedge):
    out, _ = local_wedge
    stamps = {f: (out / f / "metrics.json").stat().st_mtime_ns for f in folders(out)}
    (out / ".tmp-notes").mkdir()  # the user's: not a variant's temporary folder (.tmp-<12 hex>), which a rerun removes
    (out / ".tmp-notes" / "keep.txt").write_text("mine")
    (out / ".tmp-0123456789ab").mkdir()
    start = time.perf_counter()
    again = wedge(out, params=[*PARAMS[2:], *PARAMS[:2]])
    assert again.returncode == 0, again.stderr
    assert time.perf_counter() - start < 30
    assert "0 to run, 4 already complete" in again.stderr  # the parameters given in the other order: same ids
    assert {f: (out / f / "metrics.json").stat().st_mtime_ns for f in folders(out)} == stamps
    assert (out / ".tmp-notes" / "keep.txt").read_text() == "mine" and not (out / ".tmp-0123456789ab").exists()
    check_complete_wedge(out)


def test_a_second_wedge_into_a_running_ones_folder_is_exit_2(local_wedge):
    """It would remove the first one's unfinished variants as stale: the running driver holds DIR/.wedge.lock."""
    import fcntl

    out, _ = local_wedge
    with open(out / ".wedge.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running driver does
        second = wedge(out)
    assert second.returncode == 2
    assert f"error: --out {out}: another wedge is running into this folder" in second.stderr
    check_complete_wedge(out)


def _processes_naming(text: str) -> list[int]:
    """The pids of live processes whose command line contains ``text``."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and text in (proc / "cmdline").read_bytes().decode(errors="replace"):
                pids.append(int(proc.name))
        except OSError:
            pass
    return pids


def test_interrupted_wedge_rerun_completes_the_rest(tmp_path):
    """SIGTERM (as Ctrl-C, which shares the path): exit 143, the workers stopped (none left running, as orphans
    finishing into folders nobody renames), the unfinished folder removed; a rerun finishes the rest."""
    out = tmp_path / "w"
    cmd = [sys.executable, "-m", "crushfx.wedge", str(CAN), *PARAMS, "--out", str(out), *SMALL, "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 180
        while not (out.exists() and folders(out)) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        first = folders(out)
        assert len(first) == 1, "the first variant did not complete"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert _processes_naming(str(out)) == []
    assert "interrupted: 1 of 4 variants complete" in err
    assert folders(out) == first and not list(out.glob(".tmp-*"))  # nothing half-written left behind
    rows = read_csv(out)  # the summary of what is done: the complete variant, the rest not run
    assert sorted(r["status"] for r in rows) == ["not run"] * 3 + ["ok"]
    assert [r["id"] for r in rows if r["status"] == "ok"] == first and (out / "contact_sheet.png").is_file()
    stamp = (out / first[0] / "metrics.json").stat().st_mtime_ns
    rerun = wedge(out, "--workers", "1")
    assert rerun.returncode == 0, rerun.stderr
    assert "3 to run, 1 already complete" in rerun.stderr
    assert (out / first[0] / "metrics.json").stat().st_mtime_ns == stamp
    check_complete_wedge(out)


def test_unstable_variant_is_recorded_as_failed(tmp_path):
    out = tmp_path / "w"
    done = wedge(out, "--workers", "2", "--set", 'solver.integrator="symplectic_euler"',
                 params=["--param", 'solver.dt=["auto", 2e-3]'])  # explicit: 2e-3 s is far past its stable dt
    assert done.returncode == 1
    rows = {r["solver.dt"]: r for r in read_csv(out)}
    ok, bad = rows["auto"], rows["0.002"]
    assert ok["status"] == "ok" and ok["exit_code"] == "0" and ok["finite"] == "True"
    assert bad["status"] == "failed" and bad["exit_code"] == "3" and bad["finite"] == "False"
    assert bad["message"].startswith("unstable: simulation became non-finite") and "dt = 0.002" in bad["message"]
    assert folders(out) == [ok["id"]]  # the failed variant is not complete: it lives in failed/
    assert json.loads((out / "failed" / bad["id"] / "metrics.json").read_text())["exit_code"] == 3
    assert f"variant {bad['id']} failed" not in done.stderr  # unstable is deterministic: not retried
    assert re.search(rf"failed: {bad['id']} \(solver\.dt=0\.002\): exit 3: unstable", done.stderr)


# -- Ray ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="session", autouse=True)
def ray_token(tmp_path_factory):
    """Ray >= 2.5x starts a cluster with token authentication only when a token exists (``ray start --head`` on a
    fresh machine stops: "no authentication token was found"), and a local instance writes one to ~/.ray. As a
    user gives the nodes theirs, this module gives every Ray process it starts (they inherit the environment) a
    token of its own under the test's temporary folder: nothing is written to the home directory."""
    import secrets

    token = tmp_path_factory.mktemp("ray_auth") / "auth_token"
    token.write_text(secrets.token_hex(32))
    before = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    yield token
    if before is None:
        os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
    else:
        os.environ["RAY_AUTH_TOKEN_PATH"] = before


@pytest.fixture(scope="session", autouse=True)
def ray_tmpdir():
    """Every Ray process this module starts keeps its session files (logs, sockets, the current cluster's address)
    in a temporary folder of its own, removed at the end, instead of /tmp/ray: ``RAY_TMPDIR``, inherited. A short
    path, because Ray's socket paths under it must stay within the 107 bytes of a Unix socket name."""
    import shutil
    import tempfile

    folder = tempfile.mkdtemp(prefix="cfxray")
    before = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = folder
    yield folder
    if before is None:
        os.environ.pop("RAY_TMPDIR", None)
    else:
        os.environ["RAY_TMPDIR"] = before
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory, ray_token, ray_tmpdir):
    """A one-node cluster, as a user starts it: ``ray start --head --num-cpus 2 --block``. Stopping that one process
    (by its id) stops every Ray process it started, so the cluster is gone whatever the tests did."""
    log = open(tmp_path_factory.mktemp("ray") / "head.log", "w+")
    head = subprocess.Popen([RAY, "start", "--head", "--num-cpus", "2", "--port", "0", "--include-dashboard",
                             "false", "--disable-usage-stats", "--block"], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and head.poll() is None:
            log.seek(0)
            if "Ray runtime started" in log.read():
                break
            time.sleep(0.5)
        assert head.poll() is None, "ray start --head failed"
        yield head
    finally:
        head.terminate()
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        log.close()


def test_ray_cluster_2x2_wedge_matches_local(ray_cluster, local_wedge, tmp_path):
    out = tmp_path / "ray"
    done = wedge(out, "--engine", "ray", "--address", "auto")
    assert done.returncode == 0, done.stderr
    assert "ray: auto, 2 tasks in flight" in done.stderr
    rows = check_complete_wedge(out)
    local_rows = {r["id"]: r for r in read_csv(local_wedge[0])}
    for r in rows:  # the same variants, computed the same way on the CPU: the same numbers
        for key in ("crushed_height", "final_height", "max_strain", "yielded_springs", "steps"):
            assert r[key] == local_rows[r["id"]][key], key
    again = wedge(out, "--engine", "ray", "--address", "auto")
    assert again.returncode == 0 and "0 to run, 4 already complete" in again.stderr


def test_ray_local_instance_is_started_and_shut_down(tmp_path):
    out = tmp_path / "w"
    done = wedge(out, "--engine", "ray", "--workers", "2", params=["--param", "springs.stiffness=[40, 80]"])
    assert done.returncode == 0, done.stderr
    found = re.search(r"ray: a local instance at ([\d.]+):(\d+) \(shut down at the end\)", done.stderr)
    assert found, done.stderr
    assert len(read_csv(out)) == 2 and len(folders(out)) == 2
    with pytest.raises(OSError), socket.create_connection((found[1], int(found[2])), timeout=5):
        pass  # its GCS no longer listens: the instance was shut down
