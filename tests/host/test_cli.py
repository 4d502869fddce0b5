"""The smoke config end to end through the `python -m jaxuav.train` command line (run in
this process; real subprocesses of it are exercised by the resume and crash tests)."""

import json
import struct

import jax
import pytest

from conftest import CONFIGS


def test_smoke_run_writes_every_artefact(tmp_path, cli):
    out = tmp_path / "run"
    proc = cli("train", "--config", CONFIGS / "smoke.toml", "--out", out, "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("config.json", "metrics.jsonl", "summary.json", "learning_curve.png"):
        assert (out / name).exists(), name
    config = json.loads((out / "config.json").read_text())
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    num_updates = config["total_timesteps"] // (config["num_envs"] * config["num_steps"])
    assert [r["update"] for r in rows] == list(range(1, num_updates + 1))
    for key in ("return", "r_time", "r_safety", "r_coverage", "success_rate", "crash_rate",
                "coverage", "actor_loss", "value_loss", "entropy", "approx_kl",
                "clip_fraction", "steps_per_s"):
        assert key in rows[0], key
    assert sorted(int(p.name) for p in (out / "checkpoints").iterdir()
                  if p.name.isdigit()) == [4, 8]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["updates"] == num_updates
    assert summary["jax"] == jax.__version__  # results are labelled with the release
    assert "done in" in proc.stdout


def test_bad_override_fails_fast_with_the_key(tmp_path, cli):
    # Overrides may come before, between or after the options.
    proc = cli("train", "lrr=1e-3", "--out", tmp_path / "x", "num_envs=0",
               "env.sensing_radius=inf")
    assert proc.returncode == 2
    assert "lrr: unknown key; did you mean 'lr'?" in proc.stderr
    assert "num_envs: must be >= 1" in proc.stderr
    assert "env.sensing_radius: must be a finite number, got inf" in proc.stderr
    assert not (tmp_path / "x").exists()  # nothing written, nothing compiled


def test_a_run_directory_the_checkpointer_would_misread_is_refused(tmp_path, cli):
    # Brackets in the path are glob patterns to the checkpointer: its checkpoints would be
    # written but could never be read back, so the run is refused before it starts.
    proc = cli("train", "--config", CONFIGS / "smoke.toml", "--out", tmp_path / "seed[1]")
    assert proc.returncode == 2
    assert "seed[1]: its path holds [ ]" in proc.stderr and "glob" in proc.stderr
    assert not (tmp_path / "seed[1]").exists()


def read_scalars(event_file) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value)]} from a TensorBoard event file (TFRecord: length, crc, event,
    crc), read with the writer's own protobuf classes."""
    from tensorboardX.proto import event_pb2

    out, data, at = {}, event_file.read_bytes(), 0
    while at < len(data):
        (length,) = struct.unpack("<Q", data[at:at + 8])
        event = event_pb2.Event.FromString(data[at + 12:at + 12 + length])
        at += 12 + length + 4
        for v in event.summary.value:
            out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out


def test_tensorboard_scalars_mirror_the_metrics(tmp_path, cli):
    pytest.importorskip("tensorboardX")
    out = tmp_path / "run"
    proc = cli("train", "--config", "smoke", "--out", out, "--no-progress", "tensorboard=true")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    (event_file,) = (out / "tensorboard" / "seed0").glob("events.out.tfevents.*")
    scalars = read_scalars(event_file)
    assert [step for step, _ in scalars["return"]] == [r["update"] for r in rows]
    assert [v for _, v in scalars["return"]] == pytest.approx([r["return"] for r in rows])
    assert {"actor_loss", "success_rate", "r_time"} <= set(scalars)

