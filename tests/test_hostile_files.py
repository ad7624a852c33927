"""Hostile files, locks, full disks, closed pipes, signals, environment variables and
tampered checkpoints.

Every id in :data:`DOC_IDS` is a row of the bad-input table in ``docs/robustness.md``
(``test_robustness.test_table_matches_docs`` reads it). The rows of
:data:`FILE_ROWS` and :data:`TAMPER_ROWS` go through ``adjointdoc.cli.main`` in
this process; full disks are injected in this process and, where the machine lets
the tests mount one, met on a small tmpfs; pipes, signals, terminals and
environment variables need a process of their own.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adjointdoc import cli
from adjointdoc.checkpoint import load_checkpoint
from adjointdoc.cli.environment import THREAD_VARIABLES
from adjointdoc.locking import LOCK_NAME
from adjointdoc.scenario import Scenario

TINY = ["nx=24", "ny=24", "horizon_hours=2", "n_headings=4", "n_speeds=1",
        "kernel_supersample=2"]
#: one grid, three iterations: the checkpoints are small and the run takes seconds
SHORT = ["--levels", "1", "--maxiter", "3"]


def _run_main(capsys, argv) -> tuple[int, list[str]]:
    """``adjointdoc ARGV`` in this process: (exit code, the lines it wrote to stderr)."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines()


def _env(**change) -> dict:
    """The environment of a subprocess: one Numba thread, ``change`` set (None: unset)."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    for k in (*THREAD_VARIABLES, "MPLBACKEND", "NUMBA_THREADING_LAYER", "MPLCONFIGDIR"):
        if k != "NUMBA_NUM_THREADS":
            env.pop(k, None)
    for k, v in change.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def _cli(*args, env=None, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "adjointdoc.cli", *map(str, args)],
                          capture_output=True, text=True, env=env or _env(), timeout=timeout,
                          stdin=subprocess.DEVNULL, **kw)


def _no_leftovers(out: Path) -> None:
    """No lock and no temporary file of an atomic write left in ``out``."""
    left = sorted(p.name for p in out.iterdir() if p.name == LOCK_NAME or p.suffix == ".tmp")
    assert left == [], left


@pytest.fixture
def deadline():
    """Fail (instead of hanging) if the command blocks on a FIFO for 30 s."""
    def expired(signum, frame):
        raise TimeoutError("the command blocked reading an input that is not a regular file")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(30)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A folder with a real solution.nc and the final checkpoint of the same short run.

    The run is stopped just after solution.nc is written, before the checkpoint is
    removed: its final checkpoint (iteration 3) stays next to the solution.
    """
    import adjointdoc.io

    out = tmp_path_factory.mktemp("base") / "out"
    real = adjointdoc.io.write_netcdf

    def write_then_stop(ds, path, **kw):
        real(ds, path, **kw)
        raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(adjointdoc.io, "write_netcdf", write_then_stop)
        assert cli.main(["run", *TINY, *SHORT, "--out", str(out)]) == 130
    assert load_checkpoint(out / "checkpoint.npz").iteration == 3
    assert (out / "solution.nc").is_file() and not (out / LOCK_NAME).exists()
    return out


# --------------------------------------------------------- files that are not regular
def _fifo(t: Path, name: str = "fifo") -> Path:
    p = t / name
    os.mkfifo(p)
    return p


def _out_with(t: Path, name: str, make) -> Path:
    out = t / "out"
    out.mkdir()
    make(out / name)
    return out


def _lock_symlink(t: Path) -> list:
    outside = t / "precious.txt"
    outside.write_text("precious\n")
    out = _out_with(t, LOCK_NAME, lambda p: p.symlink_to(outside))
    return ["run", *TINY, *SHORT, "--out", out]


def _agents_fifo(t: Path) -> list:
    (t / "sol.nc").write_bytes(b"not read: the agents file is refused first")
    return ["animate", t / "sol.nc", "--agents", _fifo(t), "--out", t / "a.gif"]


#: (id, argv maker(tmp_path), excerpt of the one error line)
FILE_ROWS = [
    ("cli-run-scenario-fifo", lambda t: ["run", _fifo(t), *TINY, "--out", t / "out"],
     "scenario file '{t}/fifo' is a FIFO (named pipe), not a regular file; give the path of a "
     "TOML file"),
    ("cli-run-scenario-device", lambda t: ["run", "/dev/urandom", *TINY, "--out", t / "out"],
     "scenario file '/dev/urandom' is a character device, not a regular file"),
    ("cli-evaluate-device", lambda t: ["evaluate", "/dev/zero"],
     "file '/dev/zero' is a character device, not a regular file; give the path of a .nc file"),
    ("cli-evaluate-fifo", lambda t: ["evaluate", _fifo(t)],
     "file '{t}/fifo' is a FIFO (named pipe), not a regular file"),
    ("cli-animate-agents-fifo", _agents_fifo,
     "--agents file '{t}/fifo' is a FIFO (named pipe), not a regular file"),
    ("cli-study-file-fifo", lambda t: ["study", _fifo(t), "--out", t / "out"],
     "study file '{t}/fifo' is a FIFO (named pipe), not a regular file"),
    ("cli-run-resume-checkpoint-fifo",
     lambda t: ["run", *TINY, *SHORT, "--resume",
                "--out", _out_with(t, "checkpoint.npz", os.mkfifo)],
     "checkpoint '{t}/out/checkpoint.npz' is a FIFO (named pipe), not a regular file"),
    ("cli-run-lock-fifo",
     lambda t: ["run", *TINY, *SHORT, "--out", _out_with(t, LOCK_NAME, os.mkfifo)],
     f"the lock file '{{t}}/out/{LOCK_NAME}' is a FIFO (named pipe), not a regular file; "
     f"remove it (adjointdoc creates the lock file itself)"),
    ("cli-run-lock-folder",
     lambda t: ["run", *TINY, *SHORT, "--out", _out_with(t, LOCK_NAME, os.mkdir)],
     f"the lock file '{{t}}/out/{LOCK_NAME}' is a folder; remove it"),
    ("cli-run-lock-symlink-outside", _lock_symlink,
     f"the lock file '{{t}}/out/{LOCK_NAME}' is a symbolic link (to '{{t}}/precious.txt'); "
     f"adjointdoc writes its lock only inside the output folder, so remove the link"),
]


@pytest.mark.parametrize(("make", "match"), [pytest.param(*r[1:], id=r[0]) for r in FILE_ROWS])
def test_inputs_that_are_not_regular_files_are_refused(tmp_path, capsys, deadline, make, match):
    """Exit 2 at once (nothing blocks), one line naming the path and what it is."""
    argv = make(tmp_path)
    t0 = time.monotonic()
    code, lines = _run_main(capsys, argv)
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith(f"adjointdoc {argv[0]}: error:"), lines
    assert match.format(t=tmp_path) in lines[0], lines[0]
    assert time.monotonic() - t0 < 20
    if (tmp_path / "precious.txt").exists():  # the lock never writes outside --out
        assert (tmp_path / "precious.txt").read_text() == "precious\n"
        assert (tmp_path / "out" / LOCK_NAME).is_symlink()
    if (tmp_path / "out").is_dir():
        assert not (tmp_path / "out" / "solution.nc").exists()


def test_one_sigterm_ends_a_run_given_a_fifo(tmp_path):
    """The FIFO is refused before it is opened for reading: the process never blocks."""
    fifo = _fifo(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "adjointdoc.cli", "run", str(fifo), *TINY,
                          "--out", str(tmp_path / "out")], stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:  # blocked on the FIFO: one SIGTERM must still end it
            p.send_signal(signal.SIGTERM)
            p.communicate(timeout=30)
    assert p.returncode == 2, err
    assert "is a FIFO (named pipe), not a regular file" in err and "Traceback" not in err


def test_scenario_with_a_utf8_byte_order_mark_is_read(tmp_path):
    """A BOM (some editors write one) is dropped; the keys after it are read."""
    f = tmp_path / "bom.toml"
    f.write_bytes("\ufeff# saved by an editor\ngamma = 2\nn_agents = 30\n".encode())
    sc = Scenario.from_toml(f)
    assert (sc.gamma, sc.n_agents) == (2, 30)
    f.write_bytes(b"\xef\xbb\xbf")  # nothing but the mark: the defaults
    assert Scenario.from_toml(f) == Scenario()


def test_scenario_with_a_byte_order_mark_runs(tmp_path, capsys):
    f = tmp_path / "bom.toml"
    f.write_bytes(("\ufeff" + "\n".join(TINY) + "\n").encode())
    code, lines = _run_main(capsys, ["run", f, "--levels", "1", "--maxiter", "1",
                                     "--out", tmp_path / "out"])
    assert code == 0, lines
    assert (tmp_path / "out" / "solution.nc").is_file()


# --------------------------------------------------------------------- full disks
def _enospc(*a, **k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _resume_finishes(capsys, out: Path, *extra) -> None:
    code, lines = _run_main(capsys, ["run", *TINY, *SHORT, "--checkpoint-every", "2",
                                     "--resume", *extra, "--out", out])
    assert code == 0, lines
    assert json.loads((out / "summary.json").read_text())["iterations"] == 3
    assert (out / "solution.nc").is_file() and not (out / "checkpoint.npz").exists()
    _no_leftovers(out)


def test_disk_full_at_the_final_checkpoint_keeps_the_last_good_one(tmp_path, capsys,
                                                                   monkeypatch):
    """ENOSPC while the final checkpoint is written: exit 2, the periodic one is intact."""
    real = np.savez

    def savez(f, **arrays):
        if json.loads(str(arrays["meta"][()]))["reason"] == "final":
            f.write(b"PK\x03\x04 the first bytes")
            _enospc()
        return real(f, **arrays)

    out = tmp_path / "out"
    monkeypatch.setattr(np, "savez", savez)
    code, lines = _run_main(capsys, ["run", *TINY, *SHORT, "--checkpoint-every", "2",
                                     "--out", out])
    monkeypatch.undo()
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"adjointdoc run: error: no space left on the device writing "
                               f"'{out}/checkpoint.npz' (No space left on device"), lines[0]
    assert lines[0].endswith(f"free space, then continue with --resume (the last good "
                             f"checkpoint '{out}/checkpoint.npz', iteration 2, is kept)"), lines[0]
    ck = load_checkpoint(out / "checkpoint.npz")
    assert (ck.iteration, ck.reason) == (2, "periodic")
    assert not (out / "solution.nc").exists()
    _no_leftovers(out)
    _resume_finishes(capsys, out)


def test_disk_full_on_solution_netcdf_keeps_the_final_checkpoint(tmp_path, capsys,
                                                                 monkeypatch):
    """HDF5 hides the errno ("NetCDF: HDF error"): the free space tells a full disk."""
    import xarray as xr

    import adjointdoc.atomic

    def to_netcdf(self, path, *a, **k):
        Path(path).write_bytes(b"\x89HDF\r\n\x1a\n")
        raise RuntimeError("NetCDF: HDF error")

    out = tmp_path / "out"
    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    monkeypatch.setattr(adjointdoc.atomic, "free_bytes", lambda folder: 4096)
    code, lines = _run_main(capsys, ["run", *TINY, *SHORT, "--checkpoint-every", "2",
                                     "--out", out])
    monkeypatch.undo()
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert (f"no space left on the device writing '{out}/solution.nc' (RuntimeError: NetCDF: "
            f"HDF error; 4 kB free): free space, then continue with --resume (the last good "
            f"checkpoint '{out}/checkpoint.npz', iteration 3, is kept)") in lines[0], lines[0]
    assert load_checkpoint(out / "checkpoint.npz").reason == "final"
    assert not (out / "solution.nc").exists()
    _no_leftovers(out)
    _resume_finishes(capsys, out)


def test_netcdf_error_with_free_space_is_not_called_a_full_disk(tmp_path, capsys,
                                                                monkeypatch):
    """The same HDF error with space left is a fault of its own (exit 4), not ENOSPC."""
    import xarray as xr

    import adjointdoc.atomic

    def to_netcdf(self, path, *a, **k):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    monkeypatch.setattr(adjointdoc.atomic, "free_bytes", lambda folder: 10 << 30)
    code, lines = _run_main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "1",
                                     "--out", tmp_path / "out"])
    assert code == 4 and "no space left" not in lines[-1], lines
    Path(lines[-1].split("the full traceback is in ")[1].split(";")[0]).unlink()


def test_disk_full_on_summary_json_names_resume_with_overwrite(tmp_path, capsys, monkeypatch):
    """solution.nc is written, summary.json is not: the resume must replace solution.nc."""
    import builtins

    import adjointdoc.atomic

    def open_(file, mode="r", *a, **k):
        f = builtins.open(file, mode, *a, **k)
        if Path(file).name.startswith(".summary.json.") and "w" in mode:
            f.write = _enospc
        return f

    out = tmp_path / "out"
    monkeypatch.setattr(adjointdoc.atomic, "open", open_, raising=False)
    code, lines = _run_main(capsys, ["run", *TINY, *SHORT, "--checkpoint-every", "2",
                                     "--out", out])
    monkeypatch.undo()
    assert code == 2, lines
    assert (f"writing '{out}/summary.json' (No space left on device") in lines[0], lines[0]
    assert "free space, then continue with --resume --overwrite (the last good checkpoint" \
        in lines[0], lines[0]
    assert (out / "solution.nc").is_file() and not (out / "summary.json").exists()
    _no_leftovers(out)
    _resume_finishes(capsys, out, "--overwrite")


@contextlib.contextmanager
def _tmpfs(where: Path, size: str):
    """A tmpfs of ``size`` mounted at ``where`` (skip where mounting is not permitted)."""
    where.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("mounting a size-limited tmpfs needs root")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", str(where)], capture_output=True)


def _remount(where: Path, size: str) -> None:
    subprocess.run(["mount", "-o", f"remount,size={size}", str(where)], check=True)


def _run_on_full_disk(mnt: Path, name: str, every: str, full: str, kept: int) -> None:
    """A short run on a 700 kB tmpfs (fails at ``full``); more space; ``--resume`` finishes."""
    out = mnt / name
    args = ["run", *TINY, *SHORT, "--checkpoint-every", every, "--out", out]
    res = _cli(*args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith(f"adjointdoc run: error: no space left on the device writing "
                           f"'{out}/{full}' ("), line
    assert line.endswith(f"free space, then continue with --resume (the last good checkpoint "
                         f"'{out}/checkpoint.npz', iteration {kept}, is kept)"), line
    assert load_checkpoint(out / "checkpoint.npz").iteration == kept
    assert not (out / "solution.nc").exists()
    _no_leftovers(out)
    _remount(mnt, "16m")
    res = _cli(*args, "--resume")
    assert res.returncode == 0, res.stderr
    assert (out / "solution.nc").is_file() and not (out / "checkpoint.npz").exists()
    _no_leftovers(out)


def test_full_tmpfs_at_the_final_checkpoint(tmp_path):
    """A real full device: the checkpoints of iterations 2 and 3 do not fit side by side."""
    with _tmpfs(tmp_path / "mnt", "700k") as mnt:
        _run_on_full_disk(mnt, "out", "2", "checkpoint.npz", 2)


@pytest.mark.slow
def test_full_tmpfs_on_solution_netcdf(tmp_path):
    """A real full device under HDF5: the final checkpoint and solution.nc do not fit."""
    with _tmpfs(tmp_path / "mnt", "700k") as mnt:
        _run_on_full_disk(mnt, "out", "100", "solution.nc", 3)


# ------------------------------------------------------- closed pipes and signals
def _closed_after_one_line(args, cwd: Path) -> tuple[int, str]:
    """``adjointdoc ARGS | head -1``: the reader goes away after the first line."""
    p = subprocess.Popen([sys.executable, "-m", "adjointdoc.cli", *map(str, args)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=_env(), cwd=cwd)
    assert p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    return p.wait(timeout=120), err


def test_run_piped_into_head_finishes_and_writes_its_files(tmp_path):
    out = tmp_path / "out"
    code, err = _closed_after_one_line(["run", *TINY, "--maxiter", "4", "--out", out], tmp_path)
    assert code == 0 and "Traceback" not in err, err
    assert (out / "solution.nc").is_file() and (out / "summary.json").is_file()
    assert json.loads((out / "summary.json").read_text())["iterations"] == 4
    _no_leftovers(out)


@pytest.mark.slow
def test_verify_json_piped_into_head_is_not_an_error(tmp_path):
    code, err = _closed_after_one_line(["verify", "--quick", "--json"], tmp_path)
    assert code == 0 and err == "", err


def test_run_with_stdout_on_a_full_device_finishes(tmp_path):
    """Every print fails with ENOSPC (``> /dev/full``): the work and its files go on."""
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    out = tmp_path / "out"
    with open("/dev/full", "w") as full:
        res = subprocess.run([sys.executable, "-m", "adjointdoc.cli", "run", *TINY,
                              "--maxiter", "2", "--out", str(out)], stdout=full,
                             stderr=subprocess.PIPE, text=True, env=_env(), timeout=120)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert (out / "solution.nc").is_file() and (out / "summary.json").is_file()


def _default_sighup() -> None:
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def test_sighup_ends_a_run_like_sigterm(tmp_path):
    """Exit 130, the message naming SIGHUP and --resume, a checkpoint, no lock left."""
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "adjointdoc.cli", "run", "nx=48", "ny=48",
                          *TINY[2:], "--levels", "1", "--maxiter", "200",
                          "--checkpoint-every", "1", "--out", str(out)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env(),
                         # under nohup the test inherits SIGHUP ignored, which the command
                         # keeps on purpose: the child starts with the default disposition
                         preexec_fn=_default_sighup)
    try:
        for line in p.stdout:  # progress lines; signal once the loop is under way
            if line.startswith("iteration 3/"):
                p.send_signal(signal.SIGHUP)
                break
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    assert err.strip().splitlines() == [
        f"adjointdoc run: interrupted by SIGHUP; outputs already written are complete; "
        f"continue with --resume from '{out}/checkpoint.npz'"], err
    ck = load_checkpoint(out / "checkpoint.npz")
    assert ck.reason == "interrupted" and ck.iteration >= 3
    _no_leftovers(out)


# ------------------------------------------------------------------ terminals
def test_progress_is_shown_on_a_terminal_of_zero_width(tmp_path):
    """A fresh pseudo-terminal reports 0 x 0 (and COLUMNS=0): the bar is still drawn."""
    master, slave = pty.openpty()
    assert os.get_terminal_size(slave) == (0, 0)
    p = subprocess.Popen([sys.executable, "-m", "adjointdoc.cli", "run", *TINY, *SHORT,
                          "--out", str(tmp_path / "out")], stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=slave, env=_env(COLUMNS="0"))
    os.close(slave)
    shown = b""
    with contextlib.suppress(OSError):  # EIO once the child closed the terminal
        while select.select([master], [], [], 120)[0]:
            chunk = os.read(master, 1 << 16)
            if not chunk:
                break
            shown += chunk
    os.close(master)
    assert p.wait(timeout=120) == 0
    text = shown.decode(errors="replace")
    assert "projected_lbfgs:" in text and "3/3" in text and "P_t=" in text, repr(text)


# ------------------------------------------------------- environment variables
#: (id, environment, arguments, exit code, excerpt of stderr)
ENV_ROWS = [
    ("env-thread-count-invalid", {"NUMBA_NUM_THREADS": "0"}, ["--help"], 2,
     "adjointdoc: error: environment variable NUMBA_NUM_THREADS='0' must be a whole number "
     "of threads from 1 to "),
    ("env-thread-count-invalid", {"OMP_NUM_THREADS": "abc"}, ["run", *TINY, "--out", "o"], 2,
     "adjointdoc run: error: environment variable OMP_NUM_THREADS='abc' must be a whole "
     "number of threads from 1 to "),
    ("env-threading-layer-unknown", {"NUMBA_THREADING_LAYER": "bogus"}, ["evaluate", "x.nc"], 2,
     "adjointdoc evaluate: error: environment variable NUMBA_THREADING_LAYER='bogus' is none "
     "of Numba's threading layers"),
    ("env-numba-unparsable", {"NUMBA_OPT": "abc"}, ["--help"], 0,
     "adjointdoc: warning: environment variable NUMBA_OPT='abc' cannot be read by Numba "
     "(ValueError: "),
    ("env-tmpdir-unusable", {"TMPDIR": "/nonexistent/tmp"}, ["--help"], 0,
     "adjointdoc: warning: environment variable TMPDIR='/nonexistent/tmp' is not a writable "
     "folder; ignored"),
]


@pytest.mark.parametrize(("env", "args", "code", "match"),
                         [pytest.param(*r[1:], id=f"{r[0]}-{i}") for i, r in enumerate(ENV_ROWS)])
def test_bad_environment_variables_are_one_line(tmp_path, env, args, code, match):
    res = _cli(*args, env=_env(**env), cwd=tmp_path)
    assert res.returncode == code, res.stderr
    lines = res.stderr.strip().splitlines()
    assert "Traceback" not in res.stderr and len(lines) == 1, res.stderr
    assert lines[0].startswith(match), lines[0]
    if code == 0:
        assert res.stdout.startswith("usage: adjointdoc")
    assert not (tmp_path / "o").exists()


def test_unusable_matplotlib_settings_are_ignored_with_a_warning(tmp_path, base):
    """MPLBACKEND unknown to Matplotlib, MPLCONFIGDIR not writable: the figure is drawn."""
    png = tmp_path / "fig.png"
    res = _cli("plot", base / "solution.nc", "--out", png,
               env=_env(MPLBACKEND="bogus", MPLCONFIGDIR="/proc/adjointdoc-none"))
    assert res.returncode == 0, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith("adjointdoc plot: warning: environment variable "
                               "MPLBACKEND='bogus' is not a Matplotlib backend; ignored"), lines
    assert lines[1].startswith("adjointdoc plot: warning: environment variable MPLCONFIGDIR="
                               "'/proc/adjointdoc-none' gives Matplotlib no writable folder"), lines
    assert png.stat().st_size > 1000


# ------------------------------------------------------------ tampered checkpoints
def _meta(**change):
    def tamper(data, meta):
        meta.update(change)
    return tamper


def _history(data, meta):
    meta["history"] = {k: v[:2] for k, v in meta["history"].items()}


def _control(value):
    def tamper(data, meta):
        data["control"][0, 0, 3, 3] = value
    return tamper


def _pairs(data, meta):
    meta["state"]["pairs"] = 7


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


#: (id, tamper(arrays, meta) or a function of the path, extra arguments, excerpt)
TAMPER_ROWS = [
    ("checkpoint-j-not-a-number", _meta(J="abc"), [], "is damaged: J = 'abc' must be a finite "
     "number; delete it or run with --overwrite (start again without resume)"),
    ("checkpoint-history-truncated", _history, [],
     "is damaged: history 'objective' has 2 entries, but iteration 3 needs 4 (iterations "
     "0..3)"),
    ("checkpoint-state-bogus", _meta(state="bogus"), [],
     "is damaged: state is 'bogus', not a table of the optimiser's numbers"),
    ("checkpoint-state-pairs-missing", _pairs, [],
     "is damaged: state 'pairs' = 7, but the array state_s3 is missing"),
    ("checkpoint-control-nan", _control(np.nan), [],
     "is damaged: the control has 1 NaN or inf values; every value must be finite"),
    ("checkpoint-control-too-fast", _control(1e6), [],
     "is damaged: the control has a speed |u| of 1e+06 km/h, above the speed bound u_max = "
     "6.5 km/h of its scenario"),
    ("checkpoint-iteration-negative", _meta(iteration=-5), [],
     "is damaged: iteration = -5 must be a whole number >= 0"),
    ("checkpoint-iteration-beyond-history", _meta(iteration=10**6), [],
     "is damaged: history 'objective' has 4 entries, but iteration 1000000 needs 1000001"),
    ("checkpoint-file-truncated", _truncate, [],
     "is not a readable adjointdoc checkpoint (BadZipFile: "),
    ("checkpoint-beyond-maxiter", None, ["--maxiter", "2"],
     "is at iteration 3, beyond --maxiter 2; resume with --maxiter 3 or more, or start again "
     "with --overwrite"),
]


def _tampered(base: Path, out: Path, tamper) -> Path:
    out.mkdir()
    path = out / "checkpoint.npz"
    shutil.copy(base / "checkpoint.npz", path)
    if tamper is None:
        return path
    if tamper is _truncate:
        tamper(path)
        return path
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"][()]))
    tamper(data, meta)
    data["meta"] = np.array(json.dumps(meta))
    with open(path, "wb") as f:
        np.savez(f, **data)
    return path


@pytest.mark.parametrize(("tamper", "extra", "match"),
                         [pytest.param(*r[1:], id=r[0]) for r in TAMPER_ROWS])
def test_tampered_checkpoint_is_refused_naming_the_field(tmp_path, capsys, base, tamper, extra,
                                                         match):
    """``run --resume`` of an edited checkpoint: exit 2, the field named, nothing run."""
    out = tmp_path / "out"
    path = _tampered(base, out, tamper)
    before = path.read_bytes()
    code, lines = _run_main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "8", *extra,
                                     "--resume", "--out", out])
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith("adjointdoc run: error:"), lines
    assert f"{out}/checkpoint.npz" in lines[0] and match in lines[0], lines[0]
    assert path.read_bytes() == before and not (out / "solution.nc").exists()
    _no_leftovers(out)


def test_untampered_checkpoint_resumes_to_maxiter(tmp_path, capsys, base):
    """The checkpoint the rows above edit is a good one: it resumes from iteration 3 to 8."""
    out = tmp_path / "out"
    _tampered(base, out, None)
    code, lines = _run_main(capsys, ["run", *TINY, "--levels", "1", "--maxiter", "8",
                                     "--resume", "--out", out])
    assert code == 0, lines
    assert json.loads((out / "summary.json").read_text())["iterations"] == 8


# --------------------------------------- drawn environment variables and file kinds
#: variable -> its values, each with whether the command may run with it
ENVIRONMENT = {
    **{name: [("1", True), ("2", True), ("0", False), ("-3", False), ("abc", False),
              ("1.5", False), ("1000000000", False)] for name in THREAD_VARIABLES},
    "NUMBA_THREADING_LAYER": [("workqueue", True), ("default", True), ("bogus", False)],
    "MPLBACKEND": [("agg", True), ("bogus", True)],
    "NUMBA_OPT": [("abc", True)],
    "NUMBA_DISABLE_JIT": [("maybe", True)],
    "NUMBA_BOUNDSCHECK": [("x", True)],
    "TMPDIR": [("/nonexistent/tmp", True)],
}

#: file kinds given as the scenario of ``run`` or the file of ``evaluate``
KINDS = ("regular", "folder", "fifo", "symlink", "symlink-to-fifo", "dangling-symlink",
         "dev-null", "dev-zero", "empty", "bom", "unreadable-bytes")


def _make_input(t: Path, command: str, kind: str, solution: Path) -> tuple[Path, bool]:
    """The input of ``kind`` for ``command`` in ``t``, and whether it is a valid one."""
    good = t / "good"
    if command == "run":
        good.write_text("\n".join(TINY) + "\n")
    else:
        shutil.copy(solution, good)
    p = t / f"input-{kind}"
    if kind == "regular":
        return good, True
    if kind == "folder":
        p.mkdir()
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "symlink":
        p.symlink_to(good)
        return p, True
    elif kind == "symlink-to-fifo":
        os.mkfifo(t / "fifo")
        p.symlink_to(t / "fifo")
    elif kind == "dangling-symlink":
        p.symlink_to(t / "nowhere")
    elif kind in ("dev-null", "dev-zero"):
        return Path("/dev/" + kind[4:]), False
    elif kind == "empty":
        p.write_bytes(b"")
        return p, command == "run"  # an empty scenario is the defaults (TINY is given too)
    elif kind == "bom":
        p.write_bytes(b"\xef\xbb\xbf" + (good.read_bytes() if command == "run" else b"x"))
        return p, command == "run"
    elif kind == "unreadable-bytes":
        p.write_bytes(bytes(range(256)) * 4)
    return p, False


def _hostile_environment_and_file(tmp: Path, solution: Path, command: str, kind: str,
                                  variables: list) -> None:
    path, valid = _make_input(tmp, command, kind, solution)
    env = _env(**{name: value for name, value, _ in variables})
    valid = valid and all(ok for *_, ok in variables)
    if command == "run":
        args = ["run", path, *TINY, "--levels", "1", "--maxiter", "1", "--out", tmp / "out"]
    else:
        args = ["evaluate", path]
    res = _cli(*args, env=env, timeout=90)
    lines = res.stderr.strip().splitlines()
    why = (command, kind, variables, res.stderr[-2000:])
    assert res.returncode != 4 and "Traceback" not in res.stderr, why
    assert res.returncode == (0 if valid else 2), why
    assert all(line.startswith(f"adjointdoc {command}: ") or line.startswith("adjointdoc: ")
               for line in lines), why
    assert [line for line in lines if ": error: " in line] == ([] if valid else lines[-1:]), why


@st.composite
def environments(draw) -> list:
    """Up to two variables of :data:`ENVIRONMENT`: [(name, value, may run), ...]."""
    names = draw(st.lists(st.sampled_from(sorted(ENVIRONMENT)), max_size=2, unique=True))
    return [(name, *draw(st.sampled_from(ENVIRONMENT[name]))) for name in names]


_DRAWN = dict(command=st.sampled_from(["run", "evaluate"]), kind=st.sampled_from(KINDS),
              variables=environments())


@settings(max_examples=5, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(**_DRAWN)
def test_drawn_environment_and_file_kinds_never_crash(tmp_path_factory, base, command, kind,
                                                      variables):
    """Never exit 4 or a traceback; exit 2 with one error line exactly when something is bad."""
    _hostile_environment_and_file(tmp_path_factory.mktemp("d"), base / "solution.nc", command,
                                  kind, variables)


@pytest.mark.slow
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(**_DRAWN)
def test_drawn_environment_and_file_kinds_never_crash_many(tmp_path_factory, base, command,
                                                           kind, variables):
    _hostile_environment_and_file(tmp_path_factory.mktemp("d"), base / "solution.nc", command,
                                  kind, variables)


#: the ids of this file's rows of the bad-input table
DOC_IDS: list[str] = [
    *(r[0] for r in FILE_ROWS),
    "fifo-scenario-one-sigterm",
    "scenario-utf8-bom",
    "disk-full-final-checkpoint",
    "disk-full-solution-netcdf",
    "disk-full-summary",
    "disk-full-tmpfs",
    "stdout-closed-pipe",
    "stdout-full-device",
    "sighup-run",
    "progress-zero-width-terminal",
    *dict.fromkeys(r[0] for r in ENV_ROWS),
    "env-matplotlib-unusable",
    *(r[0] for r in TAMPER_ROWS),
    "drawn-environment-and-file-kinds",
]
