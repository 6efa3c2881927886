"""`hazardnav jobs ...` and `hazardnav worker`, called through the real CLI entry point."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import click
import pytest

from app.cli.main import main
from labeling.store import Store

REPO = Path(__file__).resolve().parents[1]
_SCRIPT = Path(sys.executable).parent / "hazardnav"
HAZARDNAV = ([str(_SCRIPT)] if _SCRIPT.exists() else
             [sys.executable, "-c", "import sys; from app.cli.main import main; sys.exit(main())"])


@pytest.fixture
def db(tmp_path: Path) -> Path:
    path = tmp_path / "cli.db"
    Store.open(path).close()
    return path


def run(db: Path, *args: str) -> int:
    return main(["--db", str(db), *args])


def test_submit_parses_typed_params(db, capsys):
    assert run(db, "jobs", "submit", "sleep", "--param", "steps=3", "-p", "step_s=0.01",
               "-p", "resume=false", "--priority", "2") == 0
    jid = int(capsys.readouterr().out.strip())
    with Store.open(db) as s:
        job = s.jobs.get(jid)
    assert job["params"] == {"steps": 3, "step_s": 0.01, "resume": False}
    assert job["priority"] == 2 and job["state"] == "queued"
    assert run(db, "jobs", "submit", "import", "-p", "format=coco", "-p",
               "path=/data/x.json", "-p", "class_map={\"Stairs\": \"staircase\"}") == 0
    jid = int(capsys.readouterr().out.strip())
    with Store.open(db) as s:
        assert s.jobs.get(jid)["params"] == {"format": "coco", "path": "/data/x.json",
                                        "class_map": {"Stairs": "staircase"}}

    assert run(db, "jobs", "submit", "count", "--params-json", '{"n": 7}',
               "--max-attempts", "1") == 0
    jid2 = int(capsys.readouterr().out.strip())
    with Store.open(db) as s:
        assert s.jobs.get(jid2)["params"] == {"n": 7} and s.jobs.get(jid2)["max_attempts"] == 1


def test_submit_refuses_bad_input_in_one_line(db, capsys):
    assert run(db, "jobs", "submit", "nope") == 1
    assert "unknown job kind 'nope'" in capsys.readouterr().err
    assert run(db, "jobs", "submit", "count", "--params-json", "{bad") != 0
    assert "not JSON" in capsys.readouterr().err
    assert run(db, "jobs", "submit", "count", "-p", "novalue") != 0
    assert "KEY=VALUE" in capsys.readouterr().err
    with Store.open(db) as s:
        assert s.jobs.find() == []


def test_submit_refuses_a_bad_value_naming_the_field_and_range(db, capsys):
    """`jobs submit finetune -p epochs=-3` used to queue a training that hung at 0 %."""
    cases = [
        (["-p", "epochs=-3"], "finetune: field 'epochs' must be an integer in [1, 1000], got -3"),
        (["-p", "lr=NaN"], "finetune: field 'lr' must be a finite number in (0, 10], got NaN"),
        (["-p", "lr=Infinity"], "field 'lr' must be a finite number in (0, 10], got Infinity"),
        (["-p", "batch_size=-2"], "field 'batch_size' must be an integer in [1, 256], got -2"),
        (["-p", "batch_size=two"], "field 'batch_size' must be an integer in [1, 256], "
                                   'got "two"'),
        (["-p", "epochs=2.5"], "field 'epochs' must be an integer in [1, 1000], got 2.5"),
        (["-p", "backbone=vgg"], "field 'backbone' must be one of "),
        (["-p", "epoch=3"], "finetune: unknown field 'epoch' (did you mean 'epochs'?); known: anchor_ratios, anchor_sizes, arch"),
        (["--params-json", '{"promote": "yes"}'], "field 'promote' must be true or false"),
    ]
    for args, message in cases:
        assert run(db, "jobs", "submit", "finetune", *args) == 1, args
        err = capsys.readouterr().err
        assert message in err, (args, err)
        assert len(err.strip().splitlines()) == 1  # one line, no traceback
    assert run(db, "jobs", "submit", "sleep", "-p", "steps=-1") == 1
    assert "sleep: field 'steps' must be an integer in [0, 1000000], got -1" in \
        capsys.readouterr().err
    with Store.open(db) as s:
        assert s.jobs.find() == []  # nothing queued
    # a refused submit does not create a store either
    fresh = db.with_name("never.db")
    assert main(["--db", str(fresh), "jobs", "submit", "sleep", "-p", "steps=-1"]) == 1
    assert not fresh.exists()


def test_params_lists_what_a_kind_accepts(db, capsys):
    assert run(db, "jobs", "params", "finetune") == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert "an integer in [1, 1000]; default 12" in lines["epochs"]
    assert "a finite number in (0, 10]; default 0.02" in lines["lr"]
    assert {"arch", "budget_minutes", "rpn_post_nms_top_n_test"} <= set(lines)
    assert run(db, "jobs", "params", "nope") == 1
    assert "unknown job kind 'nope'" in capsys.readouterr().err


def test_list_show_cancel_retry(db, capsys):
    with Store.open(db) as s:
        a = s.jobs.enqueue("sleep", {"steps": 2})
        b = s.jobs.enqueue("count", {"n": 3})
    assert run(db, "jobs") == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["id", "kind", "state", "progress", "attempts", "age", "message"]
    assert [line.split()[:3] for line in out[1:]] == [[str(b), "count", "queued"],
                                                      [str(a), "sleep", "queued"]]
    assert run(db, "jobs", "cancel", str(a)) == 0
    assert "cancelled" in capsys.readouterr().out
    assert run(db, "jobs", "--state", "cancelled", "--json") == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [a]
    assert run(db, "jobs", "retry", str(a)) == 0
    capsys.readouterr()
    assert run(db, "jobs", "show", str(a), "--json") == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["state"] == "queued" and shown["params"] == {"steps": 2}
    assert run(db, "jobs", "show", "999") == 1
    assert "no job with id 999" in capsys.readouterr().err
    assert run(db, "jobs", "retry", str(b)) == 1  # queued: nothing to retry
    assert "only failed or cancelled" in capsys.readouterr().err


def test_worker_until_idle_then_follow_exit_codes(db, capsys):
    with Store.open(db) as s:
        good = s.jobs.enqueue("count", {"n": 100})
        bad = s.jobs.enqueue("sleep", {"steps": 2, "fail_at": 0}, max_attempts=1)
    assert run(db, "worker", "--until-idle", "--lease", "2", "--poll", "0.05",
               "--kinds", "count,sleep") == 0
    capsys.readouterr()
    assert run(db, "jobs", "--follow", str(good)) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out.strip().splitlines()[-1]) == {"n": 100, "sum": 4950}
    assert "counted 100" in cap.err  # the log lines are shown
    assert run(db, "jobs", "--follow", str(bad)) == 1
    assert f"job {bad} failed: RuntimeError: demo failure at step 0" in capsys.readouterr().err


def test_follow_a_live_job_shows_progress_and_log(db, capsys):
    worker = subprocess.Popen([*HAZARDNAV, "--db", str(db), "worker", "--poll", "0.05",
                               "--kinds", "sleep"],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert run(db, "jobs", "submit", "sleep", "-p", "steps=8", "-p", "step_s=0.1",
                   "--follow") == 0
        cap = capsys.readouterr()
        assert json.loads(cap.out.strip().splitlines()[-1])["steps"] == 8
        assert "step 8/8" in cap.err and "100%" in cap.err
    finally:
        worker.send_signal(signal.SIGTERM)
        assert worker.wait(120) == 0  # a loaded machine can take long to unwind torch at exit


def test_every_jobs_command_and_option_has_help():
    from app.cli.main import cli

    for name in ("worker", "jobs"):
        cmd = cli.commands[name]
        subs = list(getattr(cmd, "commands", {}).values())
        for c in [cmd, *subs]:
            assert c.help, f"{c.name} has no help text"
            for p in c.params:
                if isinstance(p, click.Option) and p.name != "help":
                    assert p.help, f"{c.name} {p.opts} has no help text"


def test_worker_runs_under_python_dash_m(db):
    """`hazardnav serve` starts its worker as `python -m app.cli.main ... worker`."""
    with Store.open(db) as s:
        jid = s.jobs.enqueue("count", {"n": 3})
    p = subprocess.run([sys.executable, "-m", "app.cli.main", "--db", str(db), "worker",
                        "--until-idle", "--poll", "0.05", "--kinds", "count"], cwd=REPO,
                       capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    with Store.open(db) as s:
        assert s.jobs.get(jid)["state"] == "done"
