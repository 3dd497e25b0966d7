"""`redq sweep`: grids, Table 1, skip/resume/fail on the local backend, and the Ray backend."""

from __future__ import annotations

import io
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, redq

from redq_cli.algo.config import ConfigError, resolve_config
from redq_cli.runs.folders import default_run_name
from redq_cli.sweep.backends import split_cores
from redq_cli.sweep.command import default_sweep_name, preset_configs
from redq_cli.sweep.grid import parse_seeds
from redq_cli.train.session import start_run

# Two configurations x two seeds of Pendulum-v1, a few hundred steps each.
FAST = [
    "--env",
    "Pendulum-v1",
    "--steps",
    "300",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--eval-every",
    "0",
    "--hidden",
    "32,32",
]
GRID = ["--algo", "sac", "--alpha", "0.05,0.2", "--seeds", "0-1", *FAST]
NAMES = [
    "SAC_alpha0.05-Pendulum-s0",
    "SAC_alpha0.05-Pendulum-s1",
    "SAC_alpha0.2-Pendulum-s0",
    "SAC_alpha0.2-Pendulum-s1",
]


def manifest(sweep: Path) -> dict:
    return json.loads((sweep / "manifest.json").read_text())


def sessions(run: Path) -> list[dict]:
    return json.loads((run / "status.json").read_text())["sessions"]


# ---------------------------------------------------------------------------- grid parsing


def test_seed_lists_and_ranges():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("0,5,9") == [0, 5, 9]
    assert parse_seeds("0-2,7,1") == [0, 1, 2, 7]
    for bad in ("3-1", "a", "-1"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_table1_has_the_reports_configurations_and_run_counts():
    configs = preset_configs("table1", ["lunar", "bipedal"], None, {})
    assert len(configs) == 26
    lunar = [c for c in configs if c.env_id == "LunarLander-v3"]
    counts: dict[str, int] = {}
    for c in lunar:
        counts[c.experiment_id] = counts.get(c.experiment_id, 0) + 1
    assert counts == {
        "SAC_alpha0.05": 4,
        "SAC_alpha0.2": 4,
        "REDQ_alpha0.05_N5_G5_M2": 2,
        "REDQ_alpha0.2_N5_G5_M2": 2,
        "REDQ_alpha0.05_N10_G20_M2": 1,
    }
    assert {c.steps for c in lunar} == {200_000}
    assert {c.steps for c in configs if c.env_id == "BipedalWalker-v3"} == {500_000}
    assert default_sweep_name("table1", configs) == "table1-LunarLander+BipedalWalker"
    assert len({default_run_name(c) for c in configs}) == 26


def test_workers_times_threads_fit_the_cores():
    warnings = []
    assert split_cores(0, 0, runs=26, cores=16, warn=warnings.append) == (16, 1)
    assert split_cores(4, 0, runs=26, cores=16, warn=warnings.append) == (4, 4)
    assert split_cores(0, 0, runs=3, cores=16, warn=warnings.append) == (3, 5)
    assert not warnings
    split_cores(4, 8, runs=26, cores=16, warn=warnings.append)
    assert warnings and "exceeds" in warnings[0]


def test_dry_run_lists_runs_and_creates_nothing(tmp_path):
    code, out, err = redq("sweep", *GRID, "--runs-dir", tmp_path, "--dry-run", "--no-estimate")
    assert code == 0, err
    assert all(f"start    {n}" in out for n in NAMES)
    assert not any(tmp_path.iterdir())
    code, out, err = redq(
        "sweep",
        "table1",
        "--env",
        "lunar,bipedal",
        "--runs-dir",
        tmp_path,
        "--dry-run",
        "--no-estimate",
    )
    assert (
        code == 0
        and "26 runs (26 start)" in out
        and "REDQ_alpha0.05_N10_G20_M2-BipedalWalker-s0" in out
    )
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--algo", "redq", "-N", "2,5", "-M", "3", *FAST], "cannot exceed -N"),
        (["--seed", "3", *FAST], "--seed (use --seeds) cannot pass through"),
        (["--no-such-flag", *FAST], "No such option"),
        (["table1", "--algo", "sac"], "table1 fixes"),
        (["table9"], "unknown sweep preset"),
        (["--backend", "slurm", *FAST], "--backend must be local or ray"),
        (["--algo", "sac", "--env", "LunarLander-v3"], "Discrete action space"),
    ],
)
def test_invalid_sweeps_are_refused_before_anything_starts(tmp_path, args, fragment):
    code, _, err = redq("sweep", *args, "--runs-dir", tmp_path)
    assert code == 2, err
    assert fragment in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


# ---------------------------------------------------------------------------- local backend


@pytest.mark.slow  # a sweep of 4 runs, twice
def test_local_sweep_resumes_unfinished_skips_finished_and_survives_a_crash(tmp_path):
    sweep = tmp_path / "tiny"
    # An unfinished run of the grid from before: 200 of its 300 steps, with a checkpoint.
    cfg = resolve_config(
        "sac",
        env="Pendulum-v1",
        env_id="Pendulum-v1",
        alpha=0.05,
        seed=0,
        steps=200,
        start_steps=256,
        batch_size=64,
        eval_every=0,
        hidden=(32, 32),
        threads=1,
    )
    start_run(cfg, sweep, NAMES[0], quiet=True, out=lambda *_: None)

    first = redq(
        "sweep", *GRID, "--workers", "2", "--name", "tiny", "--runs-dir", tmp_path, check=True
    )
    assert "4 finished" in first.stdout
    runs = manifest(sweep)["runs"]
    assert [r["name"] for r in runs] == NAMES
    assert [r["action"] for r in runs] == ["resume", "start", "start", "start"]
    assert all(r["status"] == "finished" and r["step"] == 300 for r in runs)
    resumed = sessions(sweep / NAMES[0])
    assert [(s["start_step"], s["end_step"]) for s in resumed] == [(0, 200), (200, 300)]
    for name in NAMES:
        assert json.loads((sweep / name / "status.json").read_text())["state"] == "finished"
        assert (sweep / "logs" / f"{name}.log").exists()
        assert (
            json.loads((sweep / name / "config.json").read_text())["threads"] == 1
        )  # 2 workers x 1 thread

    # A run left unfinished with a broken checkpoint: resuming it fails, the rest are skipped.
    broken = sweep / NAMES[3]
    status = json.loads((broken / "status.json").read_text())
    (broken / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    latest = (
        broken
        / "checkpoints"
        / (broken / "checkpoints" / "latest").read_text().strip()
        / "state.pt"
    )
    latest.write_bytes(latest.read_bytes()[:100])
    before = {n: (sweep / n / "status.json").read_text() for n in NAMES[:3]}

    second = redq("sweep", *GRID, "--workers", "2", "--name", "tiny", "--runs-dir", tmp_path)
    assert second.returncode == 1, second.stdout + second.stderr
    runs = {r["name"]: r for r in manifest(sweep)["runs"]}
    assert [runs[n]["action"] for n in NAMES] == ["skip", "skip", "skip", "resume"]
    assert runs[NAMES[3]]["status"] == "failed" and "checkpoint" in runs[NAMES[3]]["error"].lower()
    assert f"failed: {NAMES[3]}" in second.stdout
    assert all(runs[n]["status"] == "finished" for n in NAMES[:3])
    assert {n: (sweep / n / "status.json").read_text() for n in NAMES[:3]} == before  # untouched


# ---------------------------------------------------------------------------- Ray backend


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def loopback_namespace():
    """A network namespace of its own with only `lo` up: nothing started in it can listen elsewhere.

    Ray swaps a loopback --node-ip-address for the host's own address and
    listens there; inside this namespace the host has no other address. Needs
    root (or CAP_SYS_ADMIN) and iproute2; skipped with the reason otherwise.
    """
    name = f"redq-test-{os.getpid()}-{secrets.token_hex(2)}"
    made = (
        subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
        if shutil.which("ip")
        else None
    )
    if made is None or made.returncode != 0:
        pytest.skip(
            "cannot make a network namespace here (needs root and iproute2's `ip netns`): "
            + (made.stderr.strip() if made is not None else "no `ip` command")
        )
    try:
        subprocess.run(["ip", "-n", name, "link", "set", "lo", "up"], check=True)
        yield ["ip", "netns", "exec", name]
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def _start_ray_head(
    prefix: list[str], env: dict, log_path: Path
) -> tuple[subprocess.Popen, int, Path] | None:
    """`ray start --head --block` on free ports; (process, port, temp dir) once it says it started,
    None if it gave up on its own start (Ray allows its node 30 s to register, which a loaded
    machine can pass)."""
    port = _free_port()
    temp_dir = Path(
        f"/tmp/redq-ray-{os.getpid()}-{secrets.token_hex(2)}"
    )  # short: Ray's socket paths
    ray_cli = Path(sys.executable).with_name("ray")
    cmd = [
        *prefix,
        str(ray_cli),
        "start",
        "--head",
        "--block",
        f"--port={port}",
        "--node-ip-address=127.0.0.1",
        "--num-cpus=2",
        "--num-gpus=0",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--temp-dir={temp_dir}",
        f"--dashboard-agent-listen-port={_free_port()}",
        f"--dashboard-agent-grpc-port={_free_port()}",
        f"--runtime-env-agent-port={_free_port()}",
        f"--metrics-export-port={_free_port()}",
        f"--ray-client-server-port={_free_port()}",
    ]
    with open(log_path, "w") as log:
        head = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    deadline = time.monotonic() + 90
    while "Ray runtime started" not in log_path.read_text():
        if head.poll() is not None or time.monotonic() > deadline:
            _stop_ray_head(head, temp_dir)
            if "timed out during startup" in log_path.read_text():
                return None
            raise AssertionError(log_path.read_text())
        time.sleep(0.5)
    return head, port, temp_dir


def _stop_ray_head(head: subprocess.Popen, temp_dir: Path) -> None:
    """Stop a head (a no-op on one that has exited) and every process it started, and remove its
    files."""
    head.send_signal(signal.SIGTERM)  # --block: stops every process this head started
    try:
        head.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)  # its own session: only the processes this test started
        head.wait()
    shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.fixture
def ray_cluster(tmp_path, loopback_namespace):
    """A real single-node Ray cluster inside the loopback-only namespace, started with `ray start
    --block`.

    Every port is picked free so parallel test runs never meet. Ray 2.5x
    enables token authentication: the test makes a token. A head that gives
    up on its own start is started again, twice at most.
    """
    pytest.importorskip("ray", reason="Ray is an optional extra (pip install -e '.[ray]')")
    env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
    log_path = tmp_path / "ray-start.log"
    for _ in range(3):
        started = _start_ray_head(loopback_namespace, env, log_path)
        if started is not None:
            break
    assert started is not None, log_path.read_text()
    head, port, temp_dir = started
    try:
        yield f"127.0.0.1:{port}", env, loopback_namespace
    finally:
        _stop_ray_head(head, temp_dir)


def _in_namespace(prefix: list[str], args: list, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*prefix, sys.executable, "-m", "redq_cli", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
        env={**env, "PYTHONUNBUFFERED": "1"},
    )


CLUSTER_ADDRESSES = """
import ipaddress, json, sys
import ray
ray.init(address=sys.argv[1], logging_level="ERROR")
nodes = ray.nodes()
gcs_host = ray.get_runtime_context().gcs_address.rsplit(":", 1)[0]
addresses = [n["NodeManagerAddress"] for n in nodes] + [gcs_host]
print(json.dumps({"addresses": addresses, "nodes": len(nodes)}))
"""


@pytest.mark.slow
def test_ray_backend_runs_a_sweep_on_a_local_cluster(tmp_path, ray_cluster):
    import ipaddress

    address, env, namespace = ray_cluster
    args = [
        "sweep",
        "--algo",
        "sac",
        "--seeds",
        "0,1",
        *FAST,
        "--backend",
        "ray",
        "--address",
        address,
        "--cpus-per-run",
        "1",
        "--name",
        "rayt",
        "--runs-dir",
        tmp_path,
    ]
    proc = _in_namespace(namespace, args, env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sweep = tmp_path / "rayt"
    runs = manifest(sweep)["runs"]
    assert [r["status"] for r in runs] == ["finished", "finished"]
    assert manifest(sweep)["backend"]["kind"] == "ray"
    for r in runs:
        status = json.loads((sweep / r["name"] / "status.json").read_text())
        assert status["state"] == "finished" and status["step"] == 300
    again = _in_namespace(namespace, args, env)
    assert again.returncode == 0 and "2 skipped" in again.stdout
    # Every address the cluster reports is a loopback one: no traffic can leave this machine.
    probe = subprocess.run(
        [*namespace, sys.executable, "-c", CLUSTER_ADDRESSES, address],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert probe.returncode == 0, probe.stderr
    reported = json.loads(probe.stdout.strip().splitlines()[-1])
    assert reported["nodes"] >= 1
    assert all(ipaddress.ip_address(a).is_loopback for a in reported["addresses"]), reported


def test_overview_table_stays_readable_with_26_runs():
    from rich.console import Console

    from redq_cli.sweep.view import OverviewRow, SweepOverview

    configs = preset_configs("table1", ["lunar", "bipedal"], None, {})
    overview = SweepOverview(
        "sweep table1", [OverviewRow(default_run_name(c), c.steps) for c in configs]
    )
    first, second = default_run_name(configs[0]), default_run_name(configs[1])
    overview.event("started", first, 0, 1000.0)
    overview.event("progress", first, 6000, -120.0, 1060.0)
    overview.event("done", second, {"status": "failed", "error": "RuntimeError: boom"})
    row = overview.rows[first]
    assert row.rate == 100.0 and row.eta_s == (200_000 - 6000) / 100.0

    def render(height: int) -> list[str]:
        overview.console = Console(width=100, height=height, record=True, file=io.StringIO())
        overview.console.print(overview.table())
        return overview.console.export_text().splitlines()

    tall = render(40)  # every run on its own unwrapped line, plus title, header and the failure
    assert len(tall) <= 40 and all(
        any(line.startswith(default_run_name(c)) for line in tall) for c in configs
    )
    assert any("RuntimeError: boom" in line for line in tall)
    short = render(15)  # finished and pending runs fold into one line; running and failed stay
    assert len(short) <= 15 and any(line.startswith(first) for line in short)
    assert any("24 finished or pending runs not shown" in line for line in short)
