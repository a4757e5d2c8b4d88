"""The reader of the documents' commands behind ``make smoke`` (tests/doc_commands.py)."""

from __future__ import annotations

from pathlib import Path

import doc_commands
from doc_commands import all_commands, extract, fill_placeholders, not_run_reason, shrink

DOC = """# Title

Prose with `make inline` that is not a command.

```bash
make sweep   # a comment after two spaces
# a comment line
.venv/bin/python -m octosweep task=wall_near \\
    seed=1
```

```text
node1:16
```

```python
import envs
```
"""


def test_extract_reads_bash_lines_and_python_blocks(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(DOC)
    commands = extract(doc)
    assert [(c.source, c.text, c.kind) for c in commands] == [
        ("doc.md:6", "make sweep", "bash"),
        ("doc.md:8", ".venv/bin/python -m octosweep task=wall_near seed=1", "bash"),
        ("doc.md:17", "import envs", "python"),
    ]


def test_training_commands_get_a_tiny_budget() -> None:
    assert shrink(".venv/bin/python -m octosweep seed=1").split()[4:] == doc_commands.TINY
    search = shrink(".venv/bin/python -m octosweep -m +search=quick").split()
    assert search[-1] == "hydra.sweeper.n_trials=2"
    assert shrink("make sweep").startswith("make sweep ARGS='epochs=1 ")
    assert "hydra.sweeper.params.seed=0" in shrink("make repro")
    assert shrink("make bench") == "make bench BENCH_ARGS=--smoke"
    assert (
        shrink(".venv/bin/python -m benchmarks.peer --tasks office")
        == ".venv/bin/python -m benchmarks.peer --tasks office --smoke"
    )
    assert shrink(".venv/bin/python -m octosweep --help") == ".venv/bin/python -m octosweep --help"
    assert (
        shrink(".venv/bin/python -m analysis.report multirun/quick")
        == ".venv/bin/python -m analysis.report multirun/quick"
    )


def test_placeholders_are_filled_or_the_command_is_skipped(tmp_path: Path) -> None:
    run = tmp_path / "multirun" / "quick" / "Task" / "seed=0"
    run.mkdir(parents=True)
    assert fill_placeholders("evaluate run_dir=multirun/quick/Task/<run>", tmp_path, None) is None
    (run / "config.yaml").write_text("seed: 0\n")
    assert (
        fill_placeholders("evaluate run_dir=multirun/quick/Task/<run>", tmp_path, None)
        == "evaluate run_dir=multirun/quick/Task/seed=0"
    )
    quoted = "octosweep \"init_from='multirun/quick/Task/<run>'\""  # a Hydra value quoted in the shell's quotes
    assert fill_placeholders(quoted, tmp_path, None) == "octosweep \"init_from='multirun/quick/Task/seed=0'\""
    url = f"x storage={doc_commands.PG_EXAMPLE_URL}"
    assert fill_placeholders(url, tmp_path, None) is None
    assert fill_placeholders(url, tmp_path, "postgresql://live") == "x storage=postgresql://live"


def test_the_documents_show_commands_and_only_known_ones_are_not_run() -> None:
    commands = all_commands()
    shown = {c.text for c in commands}
    assert {"make sweep", "make test"} <= shown
    not_run = [c for c in commands if not_run_reason(c)]
    assert {c.text for c in not_run} >= {"make test", "make smoke"}
    # Everything else runs: at most the listed exceptions are left out.
    assert len(not_run) <= len(doc_commands.NOT_RUN) + 2
    # Every command points at the line of its document it starts on.
    for command in commands:
        path, line = command.source.rsplit(":", 1)
        lines = (doc_commands.ROOT / path).read_text().splitlines()
        start = lines[int(line) - 1]
        if command.kind == "bash":
            assert start.strip() and start.split()[0] == command.text.split()[0], command
        else:
            assert lines[int(line) - 2].startswith("```python") and command.text.startswith(start), command
