import json

from typer.testing import CliRunner

from sitepose import __version__
from sitepose.cli.main import app

runner = CliRunner()


def test_version_and_help():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and __version__ in r.output
    r = runner.invoke(app, ["--help"])
    assert r.exit_code == 0
    for group in ("markers", "keypoints", "scan", "ergo", "synth", "demo"):
        assert group in r.output
    assert runner.invoke(app, ["demo", "--help"]).exit_code == 0


def test_machine_show_and_tip_error():
    r = runner.invoke(app, ["machine", "show", "midsize-20t"])
    assert r.exit_code == 0 and json.loads(r.output)["boom_m"] == 5.6
    r = runner.invoke(app, ["machine", "tip-error", "midsize-20t", "--samples", "2000"])
    d = json.loads(r.output)
    assert abs(d["simple_rule_m"] - 0.0725) < 5e-4 and d["rms_first_order_m"] > d["simple_rule_m"]


def test_bad_machine_yaml_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nboom_m: -1\nstick_m: 1\nbucket_m: 1\n")
    for target in (str(bad), str(tmp_path / "missing.yaml")):
        r = runner.invoke(app, ["machine", "show", target])
        assert r.exit_code == 2
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: ") and target in lines[0]
        assert "Traceback" not in r.output


def _commands():
    from fuzz.cases import commands  # every leaf command of the app, as the fuzz suite walks them

    return commands()


def test_every_command_has_quiet_and_verbose():
    cmds = _commands()
    assert len(cmds) >= 20
    for name, cmd in cmds.items():
        opts = {o for p in cmd.params for o in getattr(p, "opts", [])}
        assert {"--quiet", "-q", "--verbose", "-v"} <= opts, name
        assert "--install-completion" not in opts, name


def test_usage_errors_are_one_error_line_exit_2():
    cases = [(["machine", "tip-error", "--samples", "abc"], "error: --samples: input should be a valid integer"),
             (["machine", "show"], "error: MACHINE: missing (required)"),
             (["machine", "show", "midsize-20t", "--nope"], "error: --nope: no such option"),
             (["machine", "nope"], "error: sitepose machine: no such command 'nope'"),
             (["machine", "tip-error", "--point", "tip"], "error: --point: 'tip' is not one of 'boom_foot'"),
             (["machine", "tip-error", "--samples", "2000000000"], "error: --samples: must be >= 2 and <= 1e+07"),
             (["machine", "show", "midsize-20t", "--boom-deg", "nan"], "error: --boom-deg: must be a finite")]
    for argv, want in cases:
        r = runner.invoke(app, argv)
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith(want), (argv, r.output)


def test_output_under_a_file_is_exit_1_before_work(tmp_path):
    (tmp_path / "f").write_text("x")
    r = runner.invoke(app, ["ergo", "synth", "lifting", "--out", str(tmp_path / "f" / "p.json")])
    assert r.exit_code == 1 and r.output.startswith(f"error: {tmp_path / 'f' / 'p.json'}: cannot write")
    r = runner.invoke(app, ["synth", "images", "--n", "1", "--out", "/proc/sitepose-x"])
    assert r.exit_code == 1 and "error: /proc/sitepose-x: cannot write" in r.output


def test_internal_error_is_one_line_and_verbose_shows_traceback(monkeypatch):
    import sitepose.cli.machine as m

    def boom(*a, **k):
        raise KeyError("planted")

    monkeypatch.setattr(m, "load_machine", boom)
    r = runner.invoke(app, ["machine", "show", "midsize-20t"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert r.output.startswith("error: sitepose machine show: internal error (a bug") and "KeyError" in r.output
    r = runner.invoke(app, ["machine", "show", "midsize-20t", "-v"])
    assert r.exit_code == 1 and "Traceback" in r.output


def test_quiet_silences_progress_and_info(capsys):
    from sitepose.cli import _common

    @_common.new_app("t").command("x")
    def _x() -> None:
        pass

    r = runner.invoke(app, ["machine", "list", "-q"])
    assert r.exit_code == 0 and "midsize-20t" in r.output  # results still print
    _common._STATE["verbosity"] = -1
    try:
        with _common.progress() as bar:
            assert bar.disable
        _common.info("hidden")
        assert capsys.readouterr().err == ""
    finally:
        _common._STATE["verbosity"] = 0
    with _common.progress() as bar:
        assert not bar.disable
        t = bar.add_task("work", total=None)
        bar.advance(t, 40)
        text = str(bar.columns[2].render(bar.tasks[0]))
        assert text == "40"  # no '40/?' for an unknown total


def test_machine_show_json_is_strict(tmp_path):
    r = runner.invoke(app, ["machine", "show", "backhoe"])
    json.loads(r.output, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


_BARE = ("import sys\n"
         "for m in ('cv2', 'torch', 'open3d', 'mediapipe', 'matplotlib', 'pupil_apriltags', 'apriltag', 'av'):\n"
         "    sys.modules[m] = None  # as in a bare `pip install sitepose`: these imports fail\n"
         "from sitepose.cli.main import main\n"
         "sys.argv = ['sitepose', *sys.argv[1:]]\n"
         "main()\n")


def test_bare_install_scores_reba_and_names_the_missing_extra(tmp_path):
    """Without the extras, `ergo score` works, and a command that needs one says which, in one line."""
    import json
    import subprocess
    import sys

    from sitepose.core.skeleton import JOINTS

    xyz = [[0.1 * i, 0.05 * i, 1.0 + 0.02 * i] for i in range(len(JOINTS))]
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"joints": list(JOINTS), "poses": [{"frame": 0, "person": 0, "xyz_m": xyz}]}))
    run = lambda *a: subprocess.run([sys.executable, "-c", _BARE, *a], capture_output=True, text=True)  # noqa: E731
    r = run("ergo", "score", str(poses), "--out", str(tmp_path / "s.jsonl"))
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "s.jsonl").read_text().splitlines()[0])["reba"]["score"] >= 1
    r = run("markers", "track", "clip.mp4", "--rig", "rig.yaml")
    assert r.returncode == 2 and r.stderr.strip() == (
        "error: sitepose markers: needs cv2, which this install lacks: pip install 'sitepose[markers]'")
    assert "Traceback" not in r.stderr
