"""Hostile input gets a clear error, loses nothing and runs no code.

One section per part: envs and experts, the `play` command, reward model files, benchmark records and
the bench command. Each test is a case that once crashed, hung or was silently accepted.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import stagegym  # noqa: F401
from stagegym.cli import app as main_app
from tests.conftest import ENV_IDS

runner = CliRunner()

#: an ABB desk env: 5-d actions and the `control` kwarg these checks use
ABB_ID = "stagegym/KitAssembly-v0"


# ---------------------------------------------------------------------------------------------- envs
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("obs_mode", ["state", "pixels+state"])
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_diverged_step_returns_a_finite_observation_inside_the_space(env_id, obs_mode):
    """A target marker thrown to 1e40 m is finite in float64 (MuJoCo does not flag it) but overflows the
    float32 observation: the step must end the episode as unstable with an observation still in the space."""
    env = gym.make(env_id, obs_mode=obs_mode, depth=obs_mode != "state").unwrapped
    env.reset(seed=0)
    if env.model.nmocap == 0:
        pytest.skip(f"{env_id} has no mocap body to throw")
    env.data.mocap_pos[:] = 1e40
    obs, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
    assert truncated and not terminated and info["sim_unstable"] is True
    parts = obs.values() if isinstance(obs, dict) else [obs]
    assert all(np.isfinite(p).all() for p in parts)
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(env.action_space.shape))
    env.close()


@pytest.mark.parametrize("noise", [float("nan"), float("inf"), -0.1, "loud"])
def test_expert_refuses_noise_that_is_not_a_finite_std(noise):
    env = gym.make(ABB_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="noise must be a finite number >= 0"):
        env.expert(noise=noise)
    assert math.isclose(env.expert(noise=0.1).noise, 0.1)


@pytest.mark.parametrize(
    "args,match",
    [
        (["--expert", "--mistake", "bogus"], "unknown mistake 'bogus'"),
        (["--seed", "-1"], "--seed"),
        (["--expert", "--noise", "nan"], "noise must be a finite number"),
    ],
)
def test_play_rejects_bad_options_with_a_message_and_exit_2(args, match):
    result = runner.invoke(main_app, ["play", "PushBall", *args])
    assert result.exit_code == 2, result.output
    assert match in " ".join(result.output.split()) and "Traceback" not in result.output
    assert not isinstance(result.exception, (ValueError, TypeError))


# ---------------------------------------------------------------------------------------------- model files
import json  # noqa: E402
import tracemalloc  # noqa: E402
import zipfile  # noqa: E402

from stagegym.wrappers.model_file import LIMITS, ModelFileError, check_zip_bytes  # noqa: E402

PUSH = "stagegym/PushBall-v0"


@pytest.fixture(scope="module")
def st_model_path(tmp_path_factory):
    """A small fitted stage-terminal model (HOG + random forest) on Push a Ball, saved."""
    from stagegym.data import collect
    from stagegym.wrappers.stage_terminal import StageTerminalModel

    root = tmp_path_factory.mktemp("hostile")
    collect(PUSH, 3, 2, root / "push.h5", seed=30, max_steps=60, progress=False)
    path = root / "model.zip"
    StageTerminalModel(feature="hog", classifier="rf", rf_trees=10).fit(root / "push.h5").save(path)
    return path


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _rewrite(src, dst, *, doc=None, **members: bytes):
    """A copy of the model file ``src`` with ``model.json`` replaced by ``doc`` and members replaced."""
    parts = {**_members(src), **members}
    if doc is not None:
        parts["model.json"] = json.dumps(doc).encode()
    with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, data in parts.items():
            z.writestr(name, data)
    return dst


def _load_st(path):
    from stagegym.wrappers.stage_terminal import StageTerminalModel

    return StageTerminalModel.load(path)


def test_a_zip_bomb_is_refused_before_it_is_read(tmp_path):
    """A model.json of 64 MiB of zeros deflates to ~64 KB; the file is refused from the zip's directory,
    with almost no memory used (a 1.5 GiB one took 3.2 GB to load before)."""
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("model.json", "w") as fh:
            for _ in range(64):
                fh.write(bytes(2**20))
        z.writestr("arrays.safetensors", b"")
        z.writestr("stage.skops", b"")
    assert bomb.stat().st_size < 2**20
    tracemalloc.start()
    with pytest.raises(ModelFileError, match="model.json is 67108864 bytes uncompressed, over the cap"):
        _load_st(bomb)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 * 2**20, peak


def test_a_header_that_lies_about_a_size_gets_no_more_bytes_through(tmp_path):
    """The directory says model.json is 100 bytes; it inflates to 64 MiB. The bounded read stops at the
    claimed size and the file is refused as forged, again without reading the 64 MiB."""
    forged = tmp_path / "forged.zip"
    with zipfile.ZipFile(forged, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("model.json", bytes(64 * 2**20))
        z.writestr("arrays.safetensors", b"")
        z.writestr("stage.skops", b"")
    data = bytearray(forged.read_bytes())
    for sig, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):  # uncompressed size: local header, central directory
        at = data.index(sig)
        data[at + offset : at + offset + 4] = (100).to_bytes(4, "little")
    forged.write_bytes(bytes(data))
    tracemalloc.start()
    with pytest.raises(ModelFileError, match="forged or damaged|damaged or not a model file"):
        _load_st(forged)
    assert tracemalloc.get_traced_memory()[1] < 8 * 2**20
    tracemalloc.stop()


def test_a_nested_skops_zip_is_capped_too(st_model_path, tmp_path):
    inner = bytearray(_members(st_model_path)["stage.skops"])
    at = inner.index(b"PK\x01\x02")
    inner[at + 24 : at + 28] = (2**31).to_bytes(4, "little")  # one entry claims 2 GiB
    with pytest.raises(ModelFileError, match="over the cap"):
        check_zip_bytes(bytes(inner), "stage.skops")
    with pytest.raises(ModelFileError, match="stage.skops.*over the cap"):
        _load_st(_rewrite(st_model_path, tmp_path / "skops.zip", **{"stage.skops": bytes(inner)}))
    assert LIMITS.member_bytes <= LIMITS.total_bytes


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/full"])
def test_a_device_is_not_a_model_file(path):
    with pytest.raises(ModelFileError, match="not a regular file"):
        _load_st(path)


def _doc(path) -> dict:
    return json.loads(_members(path)["model.json"])


@pytest.mark.parametrize(
    "change,field",
    [
        (lambda d: {**d, "config": []}, r"model.json.config must be an object"),
        (lambda d: {**d, "version": None}, r"'version' must be a positive int"),
        (lambda d: {**d, "version": "1"}, r"'version' must be a positive int"),
        (lambda d: {**d, "num_stages": "3"}, r"model.json.num_stages must be an int"),
        (lambda d: {k: v for k, v in d.items() if k != "meta"}, r"model.json lacks the fields \['meta'\]"),
        (lambda d: {**d, "config": {**d["config"], "smoothing": "3"}}, r"model.json.config.smoothing must be an int"),
        (lambda d: [d], r"model.json must hold a JSON object, not a list"),
        (lambda d: {**d, "meta": {**d["meta"], "width": 64.5}}, r"model.json.meta.width must be an int"),
        (lambda d: {**d, "feature": {"name": "hog", "kwargs": []}}, r"model.json.feature.kwargs must be an object"),
    ],
)
def test_model_json_of_the_wrong_types_names_the_field(st_model_path, tmp_path, change, field):
    with pytest.raises(ModelFileError, match=field):
        _load_st(_rewrite(st_model_path, tmp_path / "typed.zip", doc=change(_doc(st_model_path))))


def test_a_bad_model_file_is_a_message_not_a_traceback_in_the_cli(st_model_path, tmp_path):
    from stagegym.rewards_cli import app as rewards_app

    bad = _rewrite(st_model_path, tmp_path / "bad.zip", doc={**_doc(st_model_path), "num_stages": "3"})
    result = runner.invoke(rewards_app, ["eval", str(bad), "--data", str(tmp_path / "none.h5")])
    assert result.exit_code == 2 and "num_stages must be an int" in " ".join(result.output.split())
    assert not isinstance(result.exception, (AttributeError, TypeError, KeyError))


def test_recorded_counts_must_match_the_arrays_and_estimators(st_model_path, tmp_path):
    doc = _doc(st_model_path)
    with pytest.raises(ModelFileError, match="num_stages is 99 but meta.stage_names lists 3"):
        _load_st(_rewrite(st_model_path, tmp_path / "s99.zip", doc={**doc, "num_stages": 99}))
    names = [f"stage {i}" for i in range(9)]  # counts that agree with each other, not with the arrays
    with pytest.raises(ModelFileError, match=r"perceptual.mean must be finite of shape .*\(9, "):
        _load_st(_rewrite(st_model_path, tmp_path / "n9.zip", doc={**doc, "num_stages": 9, "meta": {**doc["meta"], "stage_names": names}}))
    # a HOG with other cells gives another feature size than the classifier was fitted on
    feature = {"name": "hog", "kwargs": {**doc["feature"]["kwargs"], "pixels_per_cell": [16, 16]}}
    with pytest.raises(ModelFileError, match=r"\(num_stages, stage features\) = \(3, 324\), got \(3, 1764\)"):
        _load_st(_rewrite(st_model_path, tmp_path / "dim.zip", doc={**doc, "feature": feature, "config": {**doc["config"], "feature_kwargs": feature["kwargs"]}}))
    with pytest.raises(ModelFileError, match="config.terminal is 'rf' but the file lacks terminal.skops"):
        parts = _members(st_model_path)
        del parts["terminal.skops"]
        path = tmp_path / "noterm.zip"
        with zipfile.ZipFile(path, "w") as z:
            for name, data in parts.items():
                z.writestr(name, data)
        _load_st(path)
    assert _load_st(st_model_path).num_stages == 3


class _Tripwire:
    """A 'feature' a hostile model file could name as module:attr: building it records the call."""

    called = False

    def __init__(self, **kwargs) -> None:
        _Tripwire.called = True


def test_a_model_file_names_registered_features_only_and_holds_no_paths(st_model_path, tmp_path):
    doc = _doc(st_model_path)
    hostile = {"name": "tests.test_hardening:_Tripwire", "kwargs": {}}
    for where in ("feature", "config"):
        changed = {**doc, "feature": hostile} if where == "feature" else {**doc, "config": {**doc["config"], "feature": hostile["name"]}}
        with pytest.raises(ModelFileError, match="not a registered feature"):
            _load_st(_rewrite(st_model_path, tmp_path / f"import-{where}.zip", doc=changed))
    assert not _Tripwire.called, "a name in a model file was imported and called"
    # a CNN pointed at weights elsewhere is refused on load, not on first use
    cnn = {"name": "cnn", "kwargs": {"weights": "/elsewhere/weights.pt"}}
    outside = {**doc, "feature": cnn, "config": {**doc["config"], "feature": "cnn", "feature_kwargs": cnn["kwargs"]}}
    with pytest.raises(ModelFileError, match="files outside the model file.*self-contained"):
        _load_st(_rewrite(st_model_path, tmp_path / "cnn.zip", doc=outside))


def test_saving_a_model_that_reads_files_elsewhere_is_refused(st_model_path, tmp_path):
    from stagegym.wrappers.features.cnn import CNNFeature

    model = _load_st(st_model_path)
    model.feature = CNNFeature(weights=str(tmp_path / "w.safetensors"))
    with pytest.raises(ValueError, match="self-contained.*cannot be saved"):
        model.save(tmp_path / "out.zip")


def test_the_camera_is_part_of_the_model_and_checked(st_model_path, tmp_path):
    """A model whose file records no camera (the env's default) still refuses the wrist camera."""
    from stagegym.wrappers import make_reward
    from stagegym.wrappers.stage_terminal import plugin

    doc = _doc(st_model_path)
    assert doc["meta"]["camera"] == "desk_cam"
    no_camera = _rewrite(st_model_path, tmp_path / "nocam.zip", doc={**doc, "meta": {**doc["meta"], "camera": None}})
    assert plugin.required_env_kwargs(model_path=no_camera)["camera"] == "desk_cam"
    for path in (st_model_path, no_camera):
        with pytest.raises(ValueError, match="needs camera='desk_cam', the env has camera='yumi/wrist_cam'"):
            make_reward("stage-terminal", gym.make(PUSH, obs_mode="pixels", camera="yumi/wrist_cam"), model_path=path)
    make_reward("stage-terminal", gym.make(PUSH, obs_mode="pixels"), model_path=no_camera).close()


def test_the_tcn_reward_file_goes_through_the_same_reader(tmp_path):
    from stagegym.wrappers.tcn import TCNRewardModel, tcn_env_kwargs

    path = tmp_path / "tcn.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("model.json", json.dumps({"format": "stagegym-tcn-reward", "version": 2, "config": {}, "horizon": "40",
                                             "fitted_on": {"env_id": PUSH, "width": 64, "height": 64, "camera": None}}))
        z.writestr("arrays.safetensors", b"")
    for load in (TCNRewardModel.load, tcn_env_kwargs):
        with pytest.raises(ModelFileError, match="model.json.horizon must be an int"):
            load(path)
    with zipfile.ZipFile(path, "a") as z:
        z.writestr("payload.py", b"import os")
    with pytest.raises(ModelFileError, match=r"members \['payload.py'\] that a stagegym-tcn-reward file never holds"):
        TCNRewardModel.load(path)
    with pytest.raises(ModelFileError, match="not a regular file"):
        TCNRewardModel.load("/dev/zero")


# ---------------------------------------------------------------------------------------------- bench records
import errno  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

from stagegym.bench.store import InvalidRecordWarning, append_record, lock_path, read_records  # noqa: E402
from stagegym.bench_cli import app as bench_app  # noqa: E402
from tests.bench.test_report import PUSH as REPORT_PUSH  # noqa: E402
from tests.bench.test_report import record as report_record  # noqa: E402


def _bench_args(out, *extra: str) -> list[str]:
    return ["bench", "--env", "PushBall", "--reward", "dense", "--agent", "random", "--seeds", "0", "--episodes", "1",
            "--workers", "0", "--out", str(out), "--no-report", "--no-logs", "--quiet", *extra]  # fmt: skip


def _flat(output: str) -> str:
    return " ".join(output.split())


def test_a_second_bench_on_one_results_file_refuses_and_a_killed_one_leaves_no_lock(tmp_path):
    out = tmp_path / "results.jsonl"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from stagegym.bench.store import ResultsLock; "
         "ResultsLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(120)", str(out)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        result = runner.invoke(bench_app, _bench_args(out))
        assert result.exit_code == 1, result.output
        assert f"another stagegym bench (pid {holder.pid} on" in _flat(result.output) and "Traceback" not in result.output
        assert not out.exists(), "the refused bench ran nothing"
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # the kernel dropped the killed holder's lock: the next bench runs
    result = runner.invoke(bench_app, _bench_args(out))
    assert result.exit_code == 0, result.output
    assert len(read_records(out)) == 1 and lock_path(out).exists()


def _valid_and_bad_lines(path) -> None:
    append_record(path, report_record(REPORT_PUSH, "expert", "dense", 0, [1.0, 1.0, 1.0]))
    with open(path, "a") as fh:
        fh.write('{"status":"ok","key":"bogus"}\n')
        bad_metrics = report_record(REPORT_PUSH, "expert", "dense", 1, [1.0, 1.0, 1.0])
        bad_metrics["metrics"] = {k: str(v) for k, v in bad_metrics["metrics"].items()}
        fh.write(json.dumps(bad_metrics) + "\n")
        fh.write("[1, 2, 3]\n")


def test_records_of_the_wrong_schema_are_skipped_with_a_warning_naming_the_line(tmp_path):
    from stagegym.bench.report import write_report

    path = tmp_path / "results.jsonl"
    _valid_and_bad_lines(path)
    with pytest.warns(InvalidRecordWarning) as caught:
        records = read_records(path)
    assert [r["run"]["seed"] for r in records] == [0]
    messages = [str(w.message) for w in caught]
    assert any(":2: " in m and "lacks the fields ['run']" in m for m in messages)
    assert any(":3: " in m and "record.metrics.success must be a finite number" in m for m in messages)
    assert any(":4: " in m and "must be an object" in m for m in messages)
    with pytest.warns(InvalidRecordWarning):
        rep = write_report(path, tmp_path / "report", reps=50)
    assert rep.n_ok == 1
    # the bench resumes past them too (and records its own run after them)
    with pytest.warns(InvalidRecordWarning):
        result = runner.invoke(bench_app, _bench_args(path))
    assert result.exit_code == 0, result.output


def test_report_without_a_valid_record_exits_non_zero(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"status":"ok","key":"bogus"}\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InvalidRecordWarning)
        result = runner.invoke(bench_app, ["report", str(path), "--out", str(tmp_path / "rep")])
    assert result.exit_code == 1 and "holds no valid record" in _flat(result.output)
    assert not (tmp_path / "rep").exists(), "no empty report is written"


@pytest.mark.parametrize("device", ["/dev/full", "/dev/zero"])
def test_a_device_as_results_file_is_refused_at_once(tmp_path, device):
    t0 = time.perf_counter()
    result = runner.invoke(bench_app, _bench_args(device))
    assert result.exit_code == 2 and "is not a regular file" in _flat(result.output)
    result = runner.invoke(bench_app, ["report", device, "--out", str(tmp_path)])
    assert result.exit_code == 2 and "is not a regular file" in _flat(result.output)
    assert time.perf_counter() - t0 < 10
    result = runner.invoke(bench_app, _bench_args(tmp_path / "results.jsonl", "--dry-run"))
    assert result.exit_code == 0, result.output
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    if not os.access(ro, os.W_OK):  # root can write anywhere
        result = runner.invoke(bench_app, _bench_args(ro / "results.jsonl"))
        assert result.exit_code == 2 and "is not a writable directory" in _flat(result.output)


def test_a_full_disk_mid_bench_says_what_happened_and_resume_repairs_it(tmp_path, monkeypatch):
    out = tmp_path / "results.jsonl"
    args = _bench_args(out)
    args[args.index("--seeds") + 1] = "0-2"
    real_write = os.write
    calls = {"records": 0}

    def write(fd: int, data: bytes) -> int:
        if data.startswith(b'{"'):  # a record (the lock file gets "pid ...")
            calls["records"] += 1
            if calls["records"] == 2:  # the second record: half of it reaches the disk, then ENOSPC
                real_write(fd, data[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", write)
    result = runner.invoke(bench_app, args)
    monkeypatch.setattr(os, "write", real_write)
    text = _flat(result.output)
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert "No space left on device" in text and "intact" in text and "resume repairs the file" in text
    assert not isinstance(result.exception, OSError)
    with pytest.warns(UserWarning, match="truncated record"):
        assert len(read_records(out)) == 1, "the first record is intact, the cut one is not counted"
    with pytest.warns(UserWarning, match="cut it off"):
        result = runner.invoke(bench_app, args)
    assert result.exit_code == 0, result.output
    records = read_records(out)
    assert len(records) == 3 and len({r["key"] for r in records}) == 3


def test_absurd_grids_are_refused_quickly(tmp_path):
    t0 = time.perf_counter()
    result = runner.invoke(bench_app, _bench_args(tmp_path / "r.jsonl", "--dry-run", "--seeds", "0-1000000"))
    assert result.exit_code == 2 and "more than 10000 seeds" in _flat(result.output)
    result = runner.invoke(bench_app, [*_bench_args(tmp_path / "r.jsonl", "--dry-run", "--seeds", "0-3000"), "--agent", "expert", "--reward", "sparse"])
    assert result.exit_code == 2 and "= 12004 runs, more than 10000" in _flat(result.output)
    assert time.perf_counter() - t0 < 10
    from stagegym.bench.config import parse_seeds

    t0 = time.perf_counter()
    assert parse_seeds(["0-9999"]) == list(range(10_000)) and time.perf_counter() - t0 < 1


def test_module_path_agents_import_code_only_with_allow_import(tmp_path, monkeypatch):
    """A grid naming `module:Class` imports that module; without --allow-import nothing is imported."""
    marker = tmp_path / "imported"
    (tmp_path / "grid_agent_mod.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).write_text('ran')\n"
        "from stagegym.baselines.reference import RandomAgent as Agent\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    grid = tmp_path / "grid.toml"
    grid.write_text(f'agent = ["grid_agent_mod:Agent"]\nenv = ["PushBall"]\nreward = ["dense"]\nseeds = [0]\nout = "{tmp_path / "r.jsonl"}"\n')
    result = runner.invoke(bench_app, ["bench", "--config", str(grid), "--dry-run"])
    assert result.exit_code == 2 and "--allow-import" in _flat(result.output) and "grid file is code" in _flat(result.output)
    assert not marker.exists(), "the grid's module was imported without --allow-import"
    result = runner.invoke(bench_app, ["bench", "--config", str(grid), "--dry-run", "--allow-import"])
    assert result.exit_code == 0, result.output
    assert marker.read_text() == "ran"
