"""Learning curves from tensorboard logs, across a resumed run."""

from __future__ import annotations

import csv
import json

import pytest

from dribblelab.errors import DribbleError
from dribblelab.report.curves import PHASE2_FOLDERS, write_curves


def _log(folder, iterations, reward_of, wall_offset: float) -> None:
  from torch.utils.tensorboard import SummaryWriter

  writer = SummaryWriter(log_dir=str(folder))
  for it in iterations:
    walltime = wall_offset + it
    writer.add_scalar("Train/mean_reward", reward_of(it), it, walltime=walltime)
    writer.add_scalar("Train/mean_episode_length", 100.0 + it, it, walltime=walltime)
    writer.add_scalar("Perf/collection_time", 3.0, it, walltime=walltime)
    writer.add_scalar("Perf/learning_time", 1.0, it, walltime=walltime)
    writer.add_scalar("Episode_Termination/fall", 0.3, it, walltime=walltime)
    writer.add_scalar("Episode_Termination/time_out", 0.1, it, walltime=walltime)
    writer.add_scalar(
      "Episode_Metrics/robot_ball_distance", 3.0 - 0.1 * it, it, walltime=walltime
    )
    writer.add_scalar("Episode_Metrics/ball_progress", 0.05 * it, it, walltime=walltime)
  writer.close()


def test_a_resumed_stage_merges_into_one_curve(tmp_path):
  stage = tmp_path / "run" / "stage0"
  stage.mkdir(parents=True)
  (stage / "train_config.json").write_text(
    json.dumps({"num_envs": 256, "num_steps_per_env": 24})
  )
  # First session: iterations 0-9; killed, resumed from iteration 5 (a checkpoint),
  # the second session rewrites 5-9 with new values and goes on to 14.
  _log(stage, range(10), lambda it: 1.0, wall_offset=0.0)
  _log(stage, range(5, 15), lambda it: 2.0, wall_offset=1e6)
  written = write_curves(tmp_path / "run", tmp_path / "curves")
  assert [p.name for p in written] == ["curves_stage0.csv", "curves_stage0.png"]
  rows = list(csv.DictReader(written[0].open()))
  assert [int(r["iteration"]) for r in rows] == list(range(15))
  assert [float(r["return"]) for r in rows] == [1.0] * 5 + [2.0] * 10
  assert float(rows[0]["samples"]) == 256 * 24
  # Hours count 4 s of training per iteration, not the pause between sessions.
  assert float(rows[-1]["hours"]) == pytest.approx(15 * 4.0 / 3600)
  assert float(rows[3]["episode_length_s"]) == pytest.approx(103 * 0.02)
  assert float(rows[0]["fall_share"]) == pytest.approx(0.75)
  assert float(rows[0]["time_out_share"]) == pytest.approx(0.25)
  # Stage 0's own signals: how near the robot keeps to the ball, how far it moves it.
  assert float(rows[12]["robot_ball_distance_m"]) == pytest.approx(1.8)
  assert float(rows[12]["ball_progress_m"]) == pytest.approx(0.6)
  assert written[1].stat().st_size > 10_000  # a real plot


@pytest.mark.parametrize("folder_name", PHASE2_FOLDERS)
def test_phase2_curve_reads_what_distillation_logs(tmp_path, folder_name):
  from torch.utils.tensorboard import SummaryWriter

  folder = tmp_path / "run" / folder_name
  folder.mkdir(parents=True)
  (folder / "distill_config.json").write_text(
    json.dumps({"num_envs": 16, "num_steps_per_env": 32})
  )
  writer = SummaryWriter(log_dir=str(folder))
  for it in range(3):
    for key, value in (
      ("latent", 1.0 / (it + 1)),
      ("latent_spread", 0.8),
      ("ball_pos_error_m", 0.5),
      ("obs_pos", 0.2),
      ("iteration_s", 6.0),
    ):
      writer.add_scalar(f"Distill/{key}", value, it)
    if it > 0:  # iteration 0 predates the episode counts, as in an older run
      writer.add_scalar("Student_Ends/episodes", 4.0, it)
      writer.add_scalar("Student_Ends/success", 3.0, it)
      writer.add_scalar("Student_Ends/fall", 1.0, it)
      writer.add_scalar("Distill/student_ball_in_view", 0.6, it)
  writer.close()
  written = write_curves(tmp_path / "run", tmp_path / "curves")
  rows = list(csv.DictReader(written[0].open()))
  assert [float(r["latent_loss"]) for r in rows] == pytest.approx([1.0, 0.5, 1 / 3])
  assert float(rows[-1]["samples"]) == 3 * 16 * 32
  assert float(rows[-1]["hours"]) == pytest.approx(18.0 / 3600)
  assert float(rows[0]["obstacle_pos_loss_m2"]) == pytest.approx(0.2)
  assert float(rows[1]["latent_spread"]) == pytest.approx(0.8)
  # The student's episode ends: shares where counted, empty before.
  assert rows[0]["student_success_share"] == ""
  assert float(rows[1]["student_success_share"]) == pytest.approx(0.75)
  assert float(rows[1]["student_fall_share"]) == pytest.approx(0.25)
  assert float(rows[1]["student_ball_lost_share"]) == 0.0
  assert float(rows[2]["student_ball_in_view"]) == pytest.approx(0.6)
  assert written[0].name == f"curves_{folder_name}.csv"
  assert written[1].stat().st_size > 10_000  # a real plot


def test_a_run_without_logs_is_refused(tmp_path):
  with pytest.raises(DribbleError, match="holds no training logs"):
    write_curves(tmp_path, tmp_path / "curves")
  with pytest.raises(DribbleError, match="does not exist"):
    write_curves(tmp_path / "missing", tmp_path / "curves")


def test_samples_follow_the_logged_rate_across_an_env_count_change():
  from dribblelab.report.curves import logged_collection_size

  # rsl_rl logs int(samples / seconds): 6,144 samples in 5.8 s log 1059.
  assert logged_collection_size(1059.0, 5.8, 24) == 6144
  # After a resume at 1,024 envs: 24,576 samples in 23.3 s log 1054.
  assert logged_collection_size(1054.0, 23.3, 24, previous=6144) == 24576
  # A slow iteration (30 s, more than one env count fits) keeps the previous size.
  assert logged_collection_size(819.0, 30.0, 24, previous=24576) == 24576
  assert logged_collection_size(0.0, 5.0, 24) is None


def _log_stage0(
  folder, iterations: int, ends_of, distance: float, counted: bool = True
) -> None:
  """``ends_of(it)``: the (success, time-out) episode ends logged at ``it``, as the
  runner's counts (``counted``) or as rsl_rl's per-step means only."""
  from torch.utils.tensorboard import SummaryWriter

  folder.mkdir(parents=True)
  (folder / "train_config.json").write_text(
    json.dumps({"num_envs": 8, "num_steps_per_env": 24})
  )
  writer = SummaryWriter(log_dir=str(folder))
  for it in range(iterations):
    writer.add_scalar("Train/mean_reward", float(it), it)
    success, time_out = ends_of(it)
    prefix = "Episode_Ends" if counted else "Episode_Termination"
    writer.add_scalar(f"{prefix}/success", success, it)
    writer.add_scalar(f"{prefix}/time_out", time_out, it)
    # Alternating values: the block mean must average them, not pick one.
    wobble = 0.5 if it % 2 else -0.5
    writer.add_scalar("Episode_Metrics/robot_ball_distance", distance + wobble, it)
  writer.close()


def test_two_runs_are_compared_block_by_block(tmp_path):
  from dribblelab.report.curves import write_comparison

  # One success in even iterations, three time-outs in odd ones: a quarter of the
  # episode ends are successes (the mean of the per-iteration shares is a half).
  _log_stage0(
    tmp_path / "walker" / "stage0",
    120,
    lambda it: (1.0, 0.0) if it % 2 == 0 else (0.0, 3.0),
    distance=1.0,
  )
  # Older logs, without the counts: their shares are marked approximate.
  _log_stage0(
    tmp_path / "scratch" / "stage0", 100, lambda it: (0.0, 1.0), 2.5, counted=False
  )
  # A stage only one run has is not compared.
  _log_stage0(tmp_path / "walker" / "stage1", 10, lambda it: (1.0, 0.0), 0.5)
  written = write_comparison(
    [tmp_path / "walker", tmp_path / "scratch"], tmp_path / "cmp"
  )
  assert [p.name for p in written] == ["compare_stage0.png", "compare_stage0.md"]
  assert written[0].stat().st_size > 10_000
  table = written[1].read_text()
  rows = [line.split("|")[1:-1] for line in table.splitlines()[2:] if line]
  rows = [r for r in rows if r]
  # Whole 50-iteration blocks both runs reached: 0-49 and 50-99, not 100-149.
  assert [(r[0].strip(), r[1].strip()) for r in rows] == [
    ("0-49", "walker"),
    ("0-49", "scratch"),
    ("50-99", "walker"),
    ("50-99", "scratch"),
  ]
  header = [h.strip() for h in written[1].read_text().splitlines()[0].split("|")[1:-1]]
  col = {name: i for i, name in enumerate(header)}
  assert rows[0][col["success_share"]].strip() == "25.0%"
  assert rows[1][col["success_share"]].strip() == "~0.0%"
  assert "~: approximate" in table
  assert float(rows[3][col["robot_ball_distance_m"]]) == pytest.approx(2.5)
  assert float(rows[2][col["return"]]) == pytest.approx(74.5)  # mean of 50..99


def test_robust_fine_tunes_are_compared_with_the_blockers_columns(tmp_path):
  from dribblelab.report.curves import compare_columns, write_comparison

  for run in ("first", "second"):
    _log_stage0(tmp_path / run / "robust", 60, lambda it: (1.0, 1.0), 1.0)
  written = write_comparison([tmp_path / "first", tmp_path / "second"], tmp_path / "c")
  assert [p.name for p in written] == ["compare_robust.png", "compare_robust.md"]
  header = [h.strip() for h in written[1].read_text().splitlines()[0].split("|")]
  assert {"success_share", "imitation", "robot_obstacle_touched"} <= set(header)
  assert "obstacle_sensitivity" in compare_columns("stage2")
  assert "robot_obstacle_touched" not in compare_columns("stage1")


def test_a_comparison_needs_a_shared_stage(tmp_path):
  from dribblelab.report.curves import write_comparison

  _log_stage0(tmp_path / "a" / "stage0", 5, lambda it: (0.0, 1.0), distance=1.0)
  (tmp_path / "b").mkdir()
  with pytest.raises(DribbleError, match="no stage was logged by two"):
    write_comparison([tmp_path / "a", tmp_path / "b"], tmp_path / "cmp")
  with pytest.raises(DribbleError, match="check --compare"):
    write_comparison([tmp_path / "a", tmp_path / "missing"], tmp_path / "cmp")
  with pytest.raises(DribbleError, match="are the same run"):
    write_comparison([tmp_path / "a", tmp_path / "b" / ".." / "a"], tmp_path / "cmp")
  assert not (tmp_path / "cmp").exists()
