"""docs/CONTRACTS.md lists each run file's fields as octosweep/run_files.py defines them."""

from __future__ import annotations

import json
import re
from dataclasses import fields
from pathlib import Path

import pytest

from analysis.load import EPISODE_REQUIRED, PROGRESS_REQUIRED, RESULT_COLUMNS, SOLVED_COLUMNS
from octosweep.run_files import EPISODE_COLUMNS, PROGRESS_COLUMNS, RESULT_FIELDS, SOLVED_FIELDS, RunResult
from octosweep.rundir import RunDir

CONTRACTS = Path(__file__).resolve().parents[1] / "docs" / "CONTRACTS.md"


def documented(file_name: str) -> list[str]:
    """The backticked names in the first sentence of the bullet of CONTRACTS.md that
    describes ``file_name`` (its list of fields), in order."""
    text = CONTRACTS.read_text()
    match = re.search(rf"^- `{re.escape(file_name)}` \(`[\w.]+`\)(.*?)(?=^- |^#|\Z)", text, re.M | re.S)
    assert match, f"CONTRACTS.md has no bullet for {file_name}"
    first_sentence = re.split(r"\.\s", match.group(1), maxsplit=1)[0]
    return re.findall(r"`([a-z_]+)`", first_sentence)


@pytest.mark.parametrize(
    ("file_name", "defined"),
    [
        ("progress.csv", PROGRESS_COLUMNS),
        ("episodes.parquet", list(EPISODE_COLUMNS)),
        ("result.json", RESULT_FIELDS),
        ("identity.json", ["fingerprint", "versions", "commit", "kept_changes"]),
    ],
)
def test_contracts_lists_every_field_of_each_run_file(file_name, defined):
    names = [n for n in documented(file_name) if n not in ("patience",)]
    assert names == list(defined)


def test_result_json_names_its_solved_record_and_the_identity_file_its_writer():
    assert [f.name for f in fields(RunResult)] == RESULT_FIELDS
    text = CONTRACTS.read_text()
    assert "`solved` (`SolvedRecord`:" in text
    assert "threshold, patience, epoch, updates, env_steps, wall_s, cpu_s" in text
    assert ", ".join(SOLVED_FIELDS) == "threshold, patience, epoch, updates, env_steps, wall_s, cpu_s"


def test_analysis_reads_only_what_the_writers_define():
    assert set(RESULT_COLUMNS) <= set(RESULT_FIELDS)
    assert set(SOLVED_COLUMNS) <= set(SOLVED_FIELDS)
    assert set(PROGRESS_REQUIRED) <= set(PROGRESS_COLUMNS)
    assert set(EPISODE_REQUIRED) <= set(EPISODE_COLUMNS)


def test_the_identity_file_holds_what_contracts_lists(tmp_path):
    from conftest import TINY, run_job

    run_job(tmp_path, *TINY, "epochs=1", "evaluate=false")
    assert list(json.loads((tmp_path / "identity.json").read_text())) == sorted(documented("identity.json"))


def test_a_progress_csv_from_before_a_column_reads_as_its_default(tmp_path):
    old = [c for c in PROGRESS_COLUMNS if c not in ("goal_scale", "curriculum_success")]
    (tmp_path / "progress.csv").write_text(",".join(old) + "\n" + ",".join(["1"] * len(old)) + "\n")
    (record,) = RunDir(tmp_path).records()
    assert record.epoch == 1 and record.goal_scale == 1.0 and record.curriculum_success is None
