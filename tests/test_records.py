"""trials.jsonl: its schema, reading and repair (pure, no simulator)."""

from __future__ import annotations

import json

import pytest

from dribblelab.errors import BadRecordsError
from dribblelab.eval.records import (
  PerceptionSums,
  TrialRecord,
  VelocitySums,
  append_record,
  read_records,
)
from dribblelab.eval.trials import TrialAccumulator
from dribblelab.report.metrics import summarize
from dribblelab.spec import SEGMENTS


def test_torn_last_line_is_skipped_and_repaired(tmp_path):
  path = tmp_path / "trials.jsonl"
  path.write_text(json.dumps({"trial": 0}) + "\n" + '{"trial": 1, "outc')
  assert read_records(path) == [{"trial": 0}]
  assert path.read_text().endswith("outc")  # reading alone changes nothing
  assert read_records(path, repair=True) == [{"trial": 0}]
  append_record(path, {"trial": 1})
  assert read_records(path) == [{"trial": 0}, {"trial": 1}]


def test_a_whole_last_record_without_newline_is_kept_and_terminated(tmp_path):
  path = tmp_path / "trials.jsonl"
  path.write_text(json.dumps({"trial": 0}))  # killed between the record and "\n"
  assert read_records(path, repair=True) == [{"trial": 0}]
  append_record(path, {"trial": 1})
  assert read_records(path) == [{"trial": 0}, {"trial": 1}]


def test_a_broken_middle_line_is_an_error(tmp_path):
  path = tmp_path / "trials.jsonl"
  path.write_text('{"tri\n' + json.dumps({"trial": 1}) + "\n")
  with pytest.raises(BadRecordsError, match=":1:"):
    read_records(path, repair=True)
  assert path.read_text().startswith('{"tri')  # left as it was


def test_missing_file_has_no_records(tmp_path):
  assert read_records(tmp_path / "none.jsonl") == []


def _keys(schema) -> set[str]:
  return set(schema.__required_keys__ | schema.__optional_keys__)


def test_the_writer_writes_the_schema_the_readers_read(tmp_path):
  acc = TrialAccumulator("static", seed=1, trial=2, obstacle_present=True)
  acc.steps, acc.min_clearance = 50, 0.4
  record = acc.record("success", step_dt=0.02)
  assert set(record) == _keys(TrialRecord)
  assert set(record["velocity"]) == set(SEGMENTS)
  assert all(set(s) == _keys(VelocitySums) for s in record["velocity"].values())
  assert set(record["perception"]) == _keys(PerceptionSums)
  assert record["time_to_target_s"] == record["episode_time_s"] == 1.0
  path = tmp_path / "trials.jsonl"
  append_record(path, record)
  assert read_records(path) == [record]
  assert summarize(read_records(path))["SR"] == 100.0
