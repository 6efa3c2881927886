"""Job params schemas: what each kind accepts, the refusals users read, the Jobs page's number
fields, and that the schemas match the settings the kinds really read."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from app.jobs.queue import declared_kinds, find_schema
from app.jobs.registry import load_all_kinds, schema_of
from app.jobs.schema import Field, JobParamError, Schema, finite_json
from app.jobs.submit import submit_job, validate_params
from labeling.errors import StoreError

REPO = Path(__file__).resolve().parents[1]


def refusal(kind: str, params: object) -> str:
    with pytest.raises(JobParamError) as e:
        validate_params(kind, params)
    return str(e.value)


def test_every_kind_declares_a_schema():
    kinds = load_all_kinds()
    assert set(kinds) == set(declared_kinds())
    for name in kinds:
        schema = schema_of(name)
        assert schema is not None and schema.kind == name
        assert schema.max_minutes > 0


def test_refusals_name_kind_field_value_and_range():
    assert refusal("finetune", {"epochs": -3}) == \
        "finetune: field 'epochs' must be an integer in [1, 1000], got -3"
    assert refusal("finetune", {"lr": math.nan}) == \
        "finetune: field 'lr' must be a finite number in (0, 10], got NaN"
    assert refusal("finetune", {"lr": 0}).endswith("in (0, 10], got 0")
    assert refusal("finetune", {"batch_size": True}).endswith("got true")  # bool is not a count
    assert refusal("finetune", {"arch": "yolo"}).startswith(
        "finetune: field 'arch' must be one of \"baseline\", \"context\"")
    assert refusal("finetune", {"phases": [1, 4]}) == \
        "finetune: field 'phases[1]' must be one of 1, 2, 3, got 4"
    assert refusal("finetune", {"arch": "baseline", "phases": [2]}).startswith(
        "finetune: field 'phases' has phase 2, which trains the context encoder")
    assert refusal("detect", {"score_thresh": 1.5}) == \
        "detect: field 'score_thresh' must be a finite number in [0, 1], got 1.5"
    assert refusal("distance", {}) == \
        "distance: field 'run_id' is required (the detect run whose detections get distances)"
    assert "inner_fraction must be in (0, 1]" in refusal("distance", {"run_id": 1,
                                                                      "inner_fraction": 2.0})
    assert refusal("distance", {"run_id": 1, "layer_weights": [1.0, math.inf]}) == \
        "distance: field 'layer_weights[1]' must be a finite number, got Infinity"
    assert refusal("stixel_finetune", {"mount_jitter": "lots"}) == \
        ("stixel_finetune: field 'mount_jitter' must be a list of 2 finite numbers >= 0, "
         "got \"lots\"")
    assert refusal("import", {"format": "coco"}).startswith(
        "import: field 'path' is required")
    assert refusal("sleep", [1, 2]) == "sleep: params must be a JSON object, got [1, 2]"
    unknown = refusal("sleep", {"stpes": 3, "zzz": 1})
    assert unknown == ("sleep: unknown field 'stpes' (did you mean 'steps'?) (also 'zzz'); "
                       "known: crash_at, "
                       "crash_attempts, fail_at, fail_attempts, permanent, resume, step_s, steps")


def test_cleaned_params_convert_form_numbers_and_drop_unset():
    assert validate_params("finetune", {"epochs": 2.0, "lr": 1, "phases": "1,2",
                                        "name": None}) == {"epochs": 2, "lr": 1.0,
                                                           "phases": [1, 2]}
    assert validate_params("detect", {"model": 3.0}) == {"model": 3}
    assert validate_params("detect", {"model": "/models/m.pt"}) == {"model": "/models/m.pt"}
    assert validate_params("distance", {"run_id": 2, "mount": {"height": 0.6}}) == \
        {"run_id": 2, "mount": {"height": 0.6}}
    assert validate_params("sleep", None) == {}


def test_time_limits_come_from_the_budget_or_the_kind():
    spin = find_schema("spin")
    assert spin.time_limit({"budget_minutes": 1.0}) == (60.5, "its time budget of 1 min")
    assert spin.time_limit({}) == (24 * 3600.0, "the maximum run time of 1440 min")
    ft = find_schema("finetune")
    assert ft.time_limit({"budget_minutes": 4.0}) == (240 + 120 + 60, "its time budget of 4 min")


def test_nan_anywhere_in_a_free_form_value_is_refused():
    s = Schema("k", (Field("x", "any"), Field("m", "dict", item="float")))
    assert s.validate({"x": {"a": [1, 2.5, "s"]}}) == {"x": {"a": [1, 2.5, "s"]}}
    with pytest.raises(JobParamError, match=r"field 'x' must be a JSON value with finite"):
        s.validate({"x": {"a": [1, math.nan]}})
    with pytest.raises(JobParamError, match=r"field 'm.b' must be a finite number, got -Infinity"):
        s.validate({"m": {"a": 1, "b": -math.inf}})


def test_finite_json_names_what_it_replaced():
    value, replaced = finite_json({"a": math.nan, "b": [1.0, math.inf], "c": "x"})
    assert value == {"a": None, "b": [1.0, None], "c": "x"}
    assert replaced == ["result.a (nan)", "result.b[1] (inf)"]
    json.dumps(value, allow_nan=False)


def test_the_store_refuses_nan_in_params_and_results(store):
    """The last guard, for callers that bypass the schema: the column always holds JSON."""
    with pytest.raises(StoreError, match="not JSON-serialisable"):
        store.jobs.enqueue("sleep", {"step_s": math.nan})
    jid = store.jobs.enqueue("sleep", {})
    store.jobs.claim("w")
    with pytest.raises(StoreError, match="not JSON-serialisable"):
        store.jobs.finish(jid, "w", {"loss": math.inf})
    assert store.jobs.get(jid)["state"] == "running"


def test_submit_job_queues_cleaned_params_or_nothing(store):
    jid = submit_job(store, "sleep", {"steps": 3.0, "resume": None}, priority=2)
    assert store.jobs.get(jid)["params"] == {"steps": 3} and store.jobs.get(jid)["priority"] == 2
    with pytest.raises(JobParamError):
        submit_job(store, "sleep", {"steps": -1})
    assert [j["id"] for j in store.jobs.find()] == [jid]


def test_ui_jobs_write_only_under_the_allowed_folders(store, tmp_path):
    """[safe]: a job queued from the UI may only write under the store's folder or a folder
    the server was started with; `..` and symlinks are resolved before the check."""
    root, other = tmp_path / "store", tmp_path / "elsewhere"
    root.mkdir()
    other.mkdir()
    (root / "link").symlink_to(other)
    ok = submit_job(store, "export", {"format": "coco", "out_dir": str(root / "exp")},
                    write_roots=[root])
    for bad in (other / "exp", root / ".." / "elsewhere", root / "link" / "exp"):
        with pytest.raises(JobParamError, match="field 'out_dir' is .* outside the folders"):
            submit_job(store, "export", {"format": "coco", "out_dir": str(bad)},
                       write_roots=[root])
    assert [j["id"] for j in store.jobs.find()] == [ok]
    # another allowed folder (serve --allow-write), and the CLI (no roots) is not restricted
    submit_job(store, "export", {"format": "coco", "out_dir": str(other / "exp")},
               write_roots=[root, other])
    submit_job(store, "export", {"format": "coco", "out_dir": str(other / "cli")})
    assert len(store.jobs.find()) == 3


def test_nothing_in_app_queues_a_job_but_submit_job():
    """Every submit path (CLI, UI, demo) validates: only app/jobs/submit.py may call the
    store's enqueue_job (and `bench jobs`, which times that primitive itself)."""
    offenders = []
    for path in (REPO / "app").rglob("*.py"):
        if path in (REPO / "app" / "jobs" / "submit.py", REPO / "app" / "bench" / "jobs.py"):
            continue
        if re.search(r"\.enqueue_job\(", path.read_text(encoding="utf-8")):
            offenders.append(str(path.relative_to(REPO)))
    assert offenders == []


def test_detector_schemas_cover_every_setting_the_service_reads():
    from inference.detection import service
    from inference.detection.builders import ARCHS, BACKBONES

    ft = find_schema("finetune")
    missing = [k for k in (*service.TRAIN_KEYS, *service.BUILD_KEYS) if k not in ft.names()]
    assert missing == [], f"finetune settings the schema refuses: {missing}"
    # and every key the service reads by name
    read = set(re.findall(r'params(?:\.get\(|\[)"([a-z_0-9]+)"', Path(service.__file__).read_text()))
    assert sorted(read - set(ft.names())) == []
    assert ft.field("arch").choices == ARCHS and ft.field("backbone").choices == BACKBONES


def test_finetune_defaults_shown_are_the_ones_training_uses():
    """The schema's defaults are what the Jobs form shows and `jobs kinds` prints: they must be
    TrainConfig's and the builders' (a default changed there and not here misleads the user)."""
    import dataclasses

    from inference.detection.builders import DEFAULT_BACKBONE
    from inference.detection.train import TrainConfig

    ft = find_schema("finetune")
    differ = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name not in ft.names() or f.default is dataclasses.MISSING:
            continue
        want = list(f.default) if isinstance(f.default, tuple) else f.default
        got = ft.field(f.name).default
        if got is not None and got != want:
            differ[f.name] = (got, want)
    assert differ == {}, f"schema default vs TrainConfig default: {differ}"
    assert ft.field("backbone").default == DEFAULT_BACKBONE


def test_stixel_schema_choices_match_the_model():
    from inference.stixels.model import DEPTH_INPUTS, FRAME_ENCODERS, READOUTS, StixelConfig
    from inference.stixels.train import SELECTIONS, TrainSettings

    st = find_schema("stixel_finetune")
    assert set(st.field("readout").choices) == set(READOUTS)
    assert set(st.field("frame_encoder").choices) == set(FRAME_ENCODERS)
    assert set(st.field("depth_input").choices) == set(DEPTH_INPUTS)
    assert set(st.field("select").choices) == set(SELECTIONS)
    # what run_stixel_training passes on (app/jobs/kinds/perception.py) is all in the schema
    source = (REPO / "app" / "jobs" / "kinds" / "perception.py").read_text()
    passed = set(re.findall(r'"(\w+)"', source[source.index("def _config_from"):
                                              source.index("def run_stixel_training")]))
    config = set(StixelConfig.__dataclass_fields__) & passed
    ts_keys = re.search(r"ts_kw = \{k: params\[k\] for k in \((.*?)\)", source, re.S)
    train = set(TrainSettings.__dataclass_fields__) & set(re.findall(r'"(\w+)"', ts_keys[1]))
    assert config and train
    assert (config | train) - set(st.names()) == set()


def test_form_number_fields_have_the_step_and_bounds_of_their_meaning():
    """What the Jobs page builds its number inputs from (viser shows as many decimals as the
    step has, so a threshold with step 0.1 turned 0.05 into 0)."""
    from app.ui.jobs_page import number_props

    for kind in load_all_kinds():
        for f in find_schema(kind).form_fields():
            if f.type not in ("int", "float", "ref"):
                continue
            p = number_props(f)
            assert p["step"] > 0, (kind, f.name)
            lo, hi, v = p["min"], p["max"], p["initial_value"]
            assert (lo is None or v >= lo) and (hi is None or v <= hi), (kind, f.name, p)
            if f.type == "int":
                assert p["step"] == 1, (kind, f.name)
    thr = number_props(find_schema("detect").field("score_thresh"))
    assert (thr["min"], thr["max"], thr["step"]) == (0, 1, 0.01)
    lr = find_schema("finetune").field("lr")
    assert lr.step == 0.0001 and lr.min == 0 and lr.min_open
    budget = number_props(find_schema("finetune").field("budget_minutes"))
    assert budget["step"] == 0.5 and budget["min"] == 0.5 and budget["initial_value"] == 5.0
    epochs = number_props(find_schema("finetune").field("epochs"))
    assert (epochs["min"], epochs["step"]) == (1, 1)
