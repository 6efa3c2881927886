"""`stixel_finetune` and `stixels` job kinds through the real worker, and the CLI: a model is
trained from the store's labels, recorded and activated, fine-tuned with its parent recorded,
and its predicted rows stored beside the human ones."""

from __future__ import annotations

import json

import torch

from app.jobs.worker import Worker
from tests.test_stixels_data import synthetic_frames

TINY = {"conv": [[8, 3], [16, 3]], "fc": [32, 16], "iterations": 30, "batch_size": 16,
        "eval_every": 15, "checkpoint_every": 10, "threads": 1}


def _fill(store) -> list[int]:
    frames, labels = synthetic_frames(8, seed=5)
    ids = []
    for k, (f, rows) in enumerate(zip(frames, labels, strict=True)):
        split = "train" if k < 5 else ("val" if k < 7 else "test")
        iid = store.images.add(f, split=split, source="synthetic")
        store.stixels.replace(iid, rows)
        ids.append(iid)
    return ids


def _work(store) -> None:
    w = Worker(store.path, poll_s=0.05)
    try:
        w.run_until_idle()
    finally:
        w.close()


def test_finetune_then_predict_jobs(store) -> None:
    torch.set_num_threads(1)
    ids = _fill(store)
    j1 = store.jobs.enqueue("stixel_finetune", dict(TINY))
    _work(store)
    r1 = store.jobs.get(j1)
    assert r1["state"] == "done", r1.get("error")
    m1 = r1["result"]["model_id"]
    assert store.models.active("stixels")["id"] == m1 and r1["result"]["promoted"]
    assert store.models.get(m1)["metrics"]["n"] > 0
    j2 = store.jobs.enqueue("stixel_finetune", {"parent_id": m1, "iterations": 10, "batch_size": 8,
                                               "eval_every": 10, "checkpoint_every": 5, "promote": False})
    j3 = store.jobs.enqueue("stixels", {"model_id": m1, "split": "test", "threshold": 0.0})
    _work(store)
    r2, r3 = store.jobs.get(j2), store.jobs.get(j3)
    assert r2["state"] == "done", r2.get("error")
    assert store.models.get(r2["result"]["model_id"])["parent_id"] == m1
    assert store.models.active("stixels")["id"] == m1  # promote=False left the active one
    assert r3["state"] == "done", r3.get("error")
    test_ids = [i for i in ids if store.images.get(i)["split"] == "test"]
    for iid in test_ids:
        rows = store.stixels.of_image(iid, source=f"model:{m1}")
        assert rows is not None and len(rows) == 32 and all(r is None or 280 <= r < 480 for r in rows)
        assert store.stixels.of_image(iid) is not None  # human rows untouched beside them
    assert r3["result"]["images"] == len(test_ids)


def test_bad_params_fail_with_a_reason(store) -> None:
    j = store.jobs.enqueue("stixel_finetune", {"train_split": "train"})
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "failed" and "stixel labels" in r["error"]
    j = store.jobs.enqueue("stixels", {})
    _work(store)
    assert "none is active" in store.jobs.get(j)["error"]


def test_cli_train_eval_predict(store, capsys) -> None:
    from app.cli.main import main

    _fill(store)
    path = store.path
    store.close()
    torch.set_num_threads(1)
    assert main(["--db", str(path), "stixels", "train", "--iterations", "20", "--batch-size", "16", "--threads", "1"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["model_id"] >= 1
    assert main(["--db", str(path), "stixels", "eval", "--split", "test"]) == 0
    text = capsys.readouterr().out
    assert "within +-4 px" in text and json.loads(text.strip().splitlines()[-1])["n"] > 0
    assert main(["--db", str(path), "stixels", "eval", "--split", "test", "--threshold", "0.99", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["missed"] == 1.0  # all free
    assert main(["--db", str(path), "stixels", "predict", "--split", "val"]) == 0
    assert main(["--db", str(path), "stixels", "eval", "--split", "nosuch"]) == 1


def test_cli_train_sizes_readout_and_val_threshold(store, capsys) -> None:
    from app.cli.main import main
    from app.jobs.kinds.perception import stixel_model_for

    _fill(store)
    path = store.path
    store.close()
    torch.set_num_threads(1)
    assert main(["--db", str(path), "stixels", "train", "--iterations", "20", "--batch-size", "16", "--threads", "1",
                 "--filters", "8,12", "--fc", "24,16", "--readout", "pl", "--tune-threshold"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    from labeling.store import Store

    s = Store.open(path, create=False)
    try:
        row, net = stixel_model_for(s, out["model_id"])
    finally:
        s.close()
    assert net.config.conv == ((8, 3), (12, 3)) and net.config.fc == (24, 16) and net.config.readout == "pl"
    # the threshold chosen on val is stored with the model, so eval and predict use it
    assert net.config.threshold == out["threshold"] == row["metrics"]["threshold"]
    assert 0.05 <= out["threshold"] <= 0.95
    assert net.config.context_cols == 2  # the default input window: stripe + 2 px a side
    assert main(["--db", str(path), "stixels", "train", "--iterations", "5", "--filters", "8"]) == 2
    assert "--filters" in capsys.readouterr().err
    assert main(["--db", str(path), "stixels", "train", "--iterations", "5", "--context-cols", "3"]) == 2
    assert "--context-cols" in capsys.readouterr().err


def test_cli_context_cols_reaches_the_model(store, capsys) -> None:
    """A non-default --context-cols is trained into the model the job stores (a bad one is a
    usage error: test_cli_train_sizes_readout_and_val_threshold)."""
    from app.cli.main import main
    from app.jobs.kinds.perception import stixel_model_for
    from labeling.store import Store

    _fill(store)
    path = store.path
    store.close()
    torch.set_num_threads(1)
    args = ["--db", str(path), "stixels", "train", "--iterations", "4", "--batch-size", "8", "--threads", "1",
            "--filters", "4,8", "--fc", "16,8"]
    assert main([*args, "--context-cols", "0"]) == 0
    out = capsys.readouterr()
    s = Store.open(path, create=False)
    try:
        _, net = stixel_model_for(s, json.loads(out.out.strip().splitlines()[-1])["model_id"])
    finally:
        s.close()
    assert net.config.context_cols == 0 and net.config.input_size == (100, 10)


def test_experiment_command_reports_context_and_val_selection(tmp_path, capsys) -> None:
    """`hazardnav experiment stixels` end to end on a few sim frames: the model has the default
    context window and its checkpoint was chosen on val by the MSE-aware rule."""
    from app.cli.main import main

    torch.set_num_threads(1)
    db = tmp_path / "x.db"
    assert main(["--db", str(db), "experiment", "stixels", "--images", "20", "--iterations", "12", "--threads", "1",
                 "--filters", "4,8", "--fc", "16,8"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["context_cols"] == 2 and out["select"] == "mse_near_best" and out["iteration"] == 12
    assert out["test_images"] >= 1 and 0.05 <= out["threshold"] <= 0.95
    assert out["synthetic_images"] == 20


def test_experiment_warns_when_the_store_holds_another_frame_count(tmp_path, capsys) -> None:
    """A store generated with --images 20 is reused by --images 30 (frames are not added): the
    command must say so, and its JSON must carry the frame count the table is really over."""
    from app.cli.main import main

    torch.set_num_threads(1)
    db = tmp_path / "x.db"
    args = ["--db", str(db), "experiment", "stixels", "--iterations", "4", "--threads", "1",
            "--filters", "4,8", "--fc", "16,8"]
    assert main([*args, "--images", "20"]) == 0
    assert "asked for" not in capsys.readouterr().err
    assert main([*args, "--images", "30"]) == 0
    cap = capsys.readouterr()
    assert "holds 20 synthetic frames, not the 30 asked for" in cap.err
    assert json.loads(cap.out.strip().splitlines()[-1])["synthetic_images"] == 20


def test_experiment_bottom_weight_reaches_training(tmp_path, capsys) -> None:
    """`--bottom-weight` is a training setting of the experiment: it must end up in the kept
    checkpoint (the JSON reads it back from there), and a weight <= 0 is a usage error."""
    from app.cli.main import main

    torch.set_num_threads(1)
    db = tmp_path / "x.db"
    args = ["--db", str(db), "experiment", "stixels", "--images", "20", "--iterations", "4", "--threads", "1",
            "--filters", "4,8", "--fc", "16,8"]
    assert main([*args, "--bottom-weight", "3"]) == 0
    out = capsys.readouterr().out
    assert json.loads(out.strip().splitlines()[-1])["bottom_weight"] == 3.0
    assert "bottom weight 3," in out.splitlines()[0]
    assert main([*args, "--bottom-weight", "0"]) == 2


def test_the_jobs_page_form_starts_a_training_that_runs(store) -> None:
    """The Jobs page's stixel_finetune form (its fields as the page sends them: numbers as
    floats) gives a job whose iterations are the ones asked for; a fractional count is
    refused by name."""
    from app.ui.jobs_page import form_defaults, job_params

    torch.set_num_threads(1)
    _fill(store)
    fields = {name: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v)
              for name, v in form_defaults("stixel_finetune")}
    assert set(fields) == {"iterations", "depth_input", "promote"}
    fields["iterations"] = 12.0
    extra = json.dumps({k: v for k, v in TINY.items() if k != "iterations"})
    j = store.jobs.enqueue("stixel_finetune", job_params("stixel_finetune", fields, extra))
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "done", r.get("error")
    assert store.models.get(r["result"]["model_id"])["config"]["train"]["iterations"] == 12
    fields["iterations"] = 2.5
    j = store.jobs.enqueue("stixel_finetune", job_params("stixel_finetune", fields, extra))
    _work(store)
    assert "field 'iterations' must be an integer" in (store.jobs.get(j)["error"] or "")
