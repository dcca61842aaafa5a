"""The command line: groups, info --json, stats, one-line errors with nothing written, and the one
grammar every command follows (store, --quiet, --image-size, cameras, usage errors, --version,
key=value commands, --print-config)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import version

import pytest
import yaml
from typer.testing import CliRunner

from cli.common import parse_cameras, parse_image_size, parse_renames, reject_dashed, show_progress
from cli.main import app
from lpsdata.errors import LpsError
from lpsdata.store import Store
from lpstrain.config import load_config
from tests.factories import make_spec, make_store
from tests.media_factories import write_video

runner = CliRunner()


def lps(*args: str) -> subprocess.CompletedProcess:
    """``lps ARGS`` in a fresh process (stdout and stderr apart, the real exit code)."""
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "100"})


def test_help_lists_the_command_groups():
    out = runner.invoke(app, ["--help"]).output
    for group in ("ingest", "collect", "flow", "stats", "info", "train", "eval", "quickstart"):
        assert group in out


def test_command_lists_show_each_summary_on_one_line():
    """A docstring wrapped in the source is one line in ``lps --help`` on a wide terminal."""
    out = subprocess.run([sys.executable, "-m", "cli.main", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "400"}).stdout
    rows = {line.split()[1]: line for line in out.splitlines() if line.startswith("│ ") and len(line.split()) > 2}
    assert "(action, proprio, reward), store them in the dataset attrs" in rows["stats"]
    assert "Runs resume from their last checkpoint; a finished stage is reused." in rows["train"]
    sub = subprocess.run([sys.executable, "-m", "cli.main", "flow", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "400"}).stdout
    assert all(len(line.split()) > 2 for line in sub.splitlines() if line.startswith("│ ") and line.strip("│ "))


def test_eval_help_names_every_evaluation_method():
    from lpstrain.evaluate import METHODS

    out = " ".join(runner.invoke(app, ["eval", "--help"], env={"COLUMNS": "200"}).output.replace("│", " ").split())
    assert all(f"{m} (" in out or f"{m}," in out for m in METHODS), out


def test_collect_help_names_every_expert_pair_and_its_gripper():
    """``lps collect robosuite --help`` lists the pairs lpsdata.experts has, and the grippers."""
    from lpsdata.experts import EXPERT_GRIPPERS, EXPERT_TASKS

    out = " ".join(lps("collect", "robosuite", "--help").stdout.split())
    for task, robots in EXPERT_TASKS.items():
        assert f"{task} on" in out or f"{task} and" in out, task
        clause = out[out.index(task):].split(";")[0].split(". ")[0]  # up to the next pair's list
        assert all(r in clause for r in robots), (task, robots, clause)
    for gripper in set(EXPERT_GRIPPERS.values()):
        assert gripper.replace("Robotiq140Gripper", "Robotiq 140").replace("PandaGripper", "Panda gripper") in out


def test_info_json_reports_two_datasets(tmp_path):
    a = make_spec("a", cameras=("agentview", "wrist"), image_size=16, action_dim=7)
    b = make_spec("b", cameras=("front",), image_size=(24, 32), action_dim=2)
    path = make_store(tmp_path / "s.zarr", {"a": (a, [5, 6]), "b": (b, [4])})
    res = runner.invoke(app, ["info", "--store", str(path), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    by = {x["name"]: x for x in d["datasets"]}
    assert by["a"]["episodes"] == 2 and by["a"]["frames"] == 11 and by["a"]["image_size"] == [16, 16]
    assert by["b"]["episodes"] == 1 and by["b"]["action_space"]["dim"] == 2 and by["b"]["image_size"] == [24, 32]
    assert by["a"]["arrays"]["image_wrist"]["shape"] == [11, 16, 16, 3]
    assert by["a"]["flow"]["agentview"]["episodes_done"] == 0
    assert by["a"]["bytes_on_disk"] > 0
    text = runner.invoke(app, ["info", "-s", str(path)]).output
    assert "a: test / Panda / Lift  2 episodes, 11 frames" in text


def test_stats_writes_dataset_attrs_and_prints_a_table(tmp_path):
    path = make_store(tmp_path / "s.zarr")
    res = runner.invoke(app, ["stats", "--store", str(path)])
    assert res.exit_code == 0, res.output
    st = Store.open(path)["ds"].attrs["stats"]
    assert st["action"]["min"][0] == 0.0 and st["action"]["max"][0] == 2014.0
    assert set(st["action"]) == {"min", "max", "mean", "std", "q01", "q99", "count"}
    lines = res.stdout.splitlines()
    assert lines[0] == "ds: 36 frames"
    assert lines[1].split() == ["key", "min", "q01", "mean", "std", "q99", "max"]
    rows = {ln.split()[0]: ln.split() for ln in lines[2:]}
    assert set(rows) == {f"action[{i}]" for i in range(7)} | {"reward"}
    # action[0] is named by the dataset's action space (a0), then its numbers, as stored
    row = rows["action[0]"]
    assert row[1] == "a0" and [float(x) for x in row[2:]] == pytest.approx(
        [st["action"][k][0] for k in ("min", "q01", "mean", "std", "q99", "max")], rel=1e-3)
    js = runner.invoke(app, ["stats", "-s", str(path), "--json"])
    assert json.loads(js.stdout)["ds"]["action"]["max"][0] == 2014.0


def test_errors_are_one_line_and_write_nothing(tmp_path):
    res = runner.invoke(app, ["info", "--store", str(tmp_path / "missing.zarr")])
    assert res.exit_code == 1 and res.output.strip() == f"error: {tmp_path / 'missing.zarr'}: no such store"
    (tmp_path / "dir").mkdir()
    res = runner.invoke(app, ["info", "-s", str(tmp_path / "dir")])
    assert res.exit_code == 1 and "not an lps store" in res.output and "Traceback" not in res.output
    path = make_store(tmp_path / "s.zarr")
    before = sorted(p.relative_to(path) for p in path.rglob("*"))
    res = runner.invoke(app, ["stats", "--store", str(path), "--dataset", "ds", "--dataset", "nope"])
    assert res.exit_code == 1 and "no dataset 'nope' (datasets: ds)" in res.output
    assert "stats" not in Store.open(path)["ds"].attrs  # nothing written for the valid name either
    assert sorted(p.relative_to(path) for p in path.rglob("*") if ".locks" not in p.parts) == [p for p in before if ".locks" not in p.parts]
    res = runner.invoke(app, ["train", "stage=policy", "manifest=" + str(tmp_path / "m.yaml")])
    assert res.exit_code == 1 and "m.yaml: manifest not found" in res.output
    (tmp_path / "m.yaml").write_text("policy:\n  stepz: 3\n")
    res = runner.invoke(app, ["train", "stage=policy", "manifest=" + str(tmp_path / "m.yaml")])
    assert res.exit_code == 1 and "unknown key 'policy.stepz'" in res.output


def test_debug_shows_traceback(tmp_path):
    res = lps("--debug", "info", "--store", str(tmp_path / "x.zarr"))
    assert res.returncode != 0 and "Traceback" in res.stderr and "LpsError" in res.stderr


# ---------------------------------------------------------------------------------- grammar
@pytest.mark.parametrize(
    "args, message",
    [
        (["nope"], "error: lps: no such command 'nope' (see lps --help)"),
        (["flow", "compute"], "error: lps flow compute: missing option '--store' / '-s' (see lps flow compute --help)"),
        (["flow", "compute", "--store", "x.zarr", "--workers", "many"], "error: lps flow compute: invalid value for '--workers' / '-w'"),
        (["info", "--colour"], "error: lps info: no such option: --colour"),
    ],
)
def test_usage_errors_are_one_line_on_stderr_with_exit_1(args, message):
    res = runner.invoke(app, args, prog_name="lps")
    assert res.exit_code == 1, res.output
    assert res.stdout == "" and res.stderr.count("\n") == 1 and res.stderr.startswith(message), res.stderr


def test_usage_error_in_a_real_process_is_one_line():
    res = lps("flow", "compute")
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and "missing option '--store'" in res.stderr and "╭" not in res.stderr


def test_version():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"lps {version('lps')}"


def test_no_arguments_shows_the_help_and_exits_0():
    res = runner.invoke(app, [])
    assert res.exit_code == 0 and "ingest" in res.output and "Usage" in res.output


@pytest.mark.parametrize("command", [["collect", "robosuite"], ["ingest", "rosbag"], ["ingest", "oxe"], ["flow", "compute"],
                                     ["export", "robomimic"], ["train"]])
def test_help_shows_flags_without_a_type(command):
    out = lps(*command, "--help").stdout
    assert "--help" in out and "<bool>" not in out
    assert "--quiet" in out or command[0] in ("export", "train")


def test_store_is_an_option_and_the_positional_form_still_works_with_a_note(tmp_path):
    path = make_store(tmp_path / "s.zarr")
    by_option = runner.invoke(app, ["info", "--store", str(path), "--json"])
    by_short = runner.invoke(app, ["info", "-s", str(path), "--json"])
    by_position = runner.invoke(app, ["info", str(path), "--json"])
    assert by_option.exit_code == by_short.exit_code == by_position.exit_code == 0
    assert json.loads(by_option.stdout) == json.loads(by_short.stdout) == json.loads(by_position.stdout)
    assert by_option.stderr == "" and by_short.stderr == ""
    assert by_position.stderr == "note: `lps info STORE` is deprecated: write `lps info --store STORE`\n"
    res = runner.invoke(app, ["stats", str(path)])
    assert res.exit_code == 0 and "deprecated" in res.stderr and "ds: 36 frames" in res.stdout
    res = runner.invoke(app, ["info", str(path), "--store", str(tmp_path / "other.zarr")])
    assert res.exit_code == 1 and "the store is given twice" in res.stderr
    res = runner.invoke(app, ["info"])
    assert res.exit_code == 1 and res.stderr.strip() == "error: lps info: missing option '--store' / '-s' (see lps info --help)"


def test_image_size_forms():
    assert parse_image_size("84") == (84, 84) == parse_image_size("84x84")
    assert parse_image_size("96x128") == (96, 128) == parse_image_size(" 96 X 128 ")
    for bad in ("0", "84x", "x84", "abc", "84x0", "-3"):
        with pytest.raises(LpsError, match=f"--image-size '{bad}': expected SIZE or HxW"):
            parse_image_size(bad)


def test_image_size_forms_on_a_command(tmp_path):
    video = write_video(tmp_path / "p.avi", n_frames=20, fps=20.0)
    store = tmp_path / "s.zarr"
    for name, size in (("square", "24"), ("rect", "24x32")):
        res = runner.invoke(app, ["ingest", "video", str(video), "-s", str(store), "-d", name, "--image-size", size, "-q"])
        assert res.exit_code == 0, res.output
    with Store.open(store) as s:
        assert s["square"].spec.image_size == (24, 24) and s["rect"].spec.image_size == (24, 32)
    res = runner.invoke(app, ["ingest", "video", str(video), "-s", str(store), "-d", "bad", "--image-size", "24by32"])
    assert res.exit_code == 1 and res.output.strip() == "error: --image-size '24by32': expected SIZE or HxW (e.g. 84 or 96x128)"


def test_quiet_and_the_deprecated_progress_flags(tmp_path):
    assert show_progress(False) and not show_progress(True)
    video = write_video(tmp_path / "p.avi", n_frames=20, fps=20.0)
    res = runner.invoke(app, ["ingest", "video", str(video), "-s", str(tmp_path / "s.zarr"), "-d", "v", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert res.stderr.strip() == "note: --no-progress is deprecated: write --quiet (-q)"
    res = runner.invoke(app, ["ingest", "video", str(video), "-s", str(tmp_path / "s.zarr"), "-d", "v", "--quiet"])
    assert res.exit_code == 0 and res.stderr == "", res.stderr  # no bar, no note


def test_camera_lists_comma_separated_or_repeated():
    assert parse_cameras("agentview,robot0_eye_in_hand") == ["agentview", "robot0_eye_in_hand"]
    assert parse_cameras(["agentview", "robot0_eye_in_hand"]) == ["agentview", "robot0_eye_in_hand"]
    assert parse_cameras(["a,b", " c "]) == ["a", "b", "c"]
    assert parse_cameras(None) is None and parse_cameras([]) is None
    with pytest.raises(LpsError, match="--cameras names camera 'a' twice"):
        parse_cameras(["a,b", "a"])
    with pytest.raises(LpsError, match="empty camera name"):
        parse_cameras("a,,b")
    assert parse_renames(["primary=agentview,wrist=eye"]) == {"primary": "agentview", "wrist": "eye"}
    assert parse_renames(["primary=agentview", "wrist=eye"]) == {"primary": "agentview", "wrist": "eye"}
    with pytest.raises(LpsError, match="expected CAMERA=NAME"):
        parse_renames(["primary"])


@pytest.mark.parametrize(
    "args, right",
    [
        (["--stage", "policy"], "write stage=policy, not --stage policy"),
        (["stage=policy", "--device", "cuda"], "write device=cuda, not --device cuda"),
        (["stage=policy", "--device=cuda:1"], "write device=cuda:1, not --device=cuda:1"),
        (["stage=policy", "--finetune.steps", "3"], "write finetune.steps=3, not --finetune.steps 3"),
        (["stage=policy", "--resume"], "write resume=VALUE, not --resume"),
    ],
)
def test_train_refuses_options_with_the_key_value_form(args, right):
    res = runner.invoke(app, ["train", *args])
    assert res.exit_code == 1
    assert res.stderr.strip() == f"error: lps train takes key=value arguments: {right} (see lps train --help)"
    with pytest.raises(LpsError, match="lps eval takes key=value"):
        reject_dashed(["--episodes", "5"], "eval")


def test_print_config_prints_the_resolved_manifest_and_trains_nothing(tmp_path):
    manifest = tmp_path / "m.yaml"
    manifest.write_text(yaml.safe_dump({"name": "pc", "preset": "tiny", "runs_dir": str(tmp_path / "runs"),
                                        "policy": {"steps": 7}}))
    res = runner.invoke(app, ["train", "stage=policy", f"manifest={manifest}", "policy.steps=9", "device=cpu", "--print-config"])
    assert res.exit_code == 0, res.output
    printed = yaml.safe_load(res.stdout)
    assert printed["name"] == "pc" and printed["policy"]["steps"] == 9 and printed["device"] == "cpu"
    assert not (tmp_path / "runs").exists()  # nothing trained, nothing written
    # what it prints is a manifest that resolves to the same config
    again = tmp_path / "again.yaml"
    again.write_text(res.stdout)
    assert load_config(again).to_dict() == load_config(manifest, ["policy.steps=9", "device=cpu"]).to_dict()
    ev = runner.invoke(app, ["eval", f"manifest={manifest}", "episodes=3", "--print-config"])
    assert ev.exit_code == 0 and yaml.safe_load(ev.stdout)["eval"]["episodes"] == 3
    shown = runner.invoke(app, ["config", "show", f"manifest={manifest}", "policy.steps=9", "device=cpu", "--json"])
    assert shown.exit_code == 0 and json.loads(shown.stdout) == printed
    bad = runner.invoke(app, ["config", "show", f"manifest={manifest}", "policy.stepz=9"])
    assert bad.exit_code == 1 and "unknown key 'policy.stepz'" in bad.stderr


@pytest.mark.sim
def test_robosuite_import_is_quiet_but_keeps_its_other_warnings():
    code = ("import logging; from lpsdata.sim import import_robosuite; import_robosuite(); "
            "logging.getLogger('robosuite_logs').warning('a real warning'); "
            "logging.getLogger('robosuite_logs').info('chatter')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "a real warning" in res.stderr and "chatter" not in res.stderr
    for notice in ("private macro", "robosuite_models", "mink"):
        assert notice not in res.stderr, res.stderr
