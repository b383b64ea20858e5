"""Guards: the README's commands, every CLI command, every topic's schema."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from schemas import codec, topics
from schemas.messages import MESSAGE_TYPES
from services.app import cli

ROOT = Path(__file__).resolve().parents[1]


def test_readme_opens_with_the_demo_and_test_commands_and_ci_runs_the_second():
    head = (ROOT / "README.md").read_text().splitlines()[:6]
    assert any(line.startswith("./run.sh demo") for line in head)
    assert any(line.startswith("./run.sh test") for line in head)
    assert "./run.sh test" in (ROOT / ".ci" / "run").read_text()
    assert "demo)" in (ROOT / "run.sh").read_text() and "test)" in (ROOT / "run.sh").read_text()


def test_every_command_is_installed_and_has_help(capsys):
    for name, command in cli.COMMANDS.items():
        assert callable(command.runner()), name
        with pytest.raises(SystemExit) as exc:
            cli.main([name, "--help"])
        assert exc.value.code == 0, name
    assert "usage: twingrasp" in capsys.readouterr().out


def test_every_topic_has_a_model_with_a_json_schema_and_every_model_a_topic():
    used = set()
    for topic in topics.ALL_TOPICS:
        assert topic.model in MESSAGE_TYPES
        used.add(topic.model)
        if topic.request is not None:
            used.add(topic.request)
        assert codec.json_schema(topic.model)["title"] == topic.model.SCHEMA
        key = topic.key("p", **{n: "x" for n in ("vehicle", "service") if "{" + n + "}" in topic.template})
        assert topic.match(key, "p") is not None
    assert used == set(MESSAGE_TYPES)
    assert topics.topic_for_key("p/alpha/camera/points", "p") is topics.CAMERA
    assert topics.topic_for_key("p/alpha/camera/other", "p") is None


@pytest.mark.service
def test_schemas_command_writes_every_schema(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "services", "schemas", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    written = {p.stem for p in tmp_path.glob("*.json")}
    assert written == {m.SCHEMA for m in MESSAGE_TYPES}
    assert json.loads((tmp_path / "CameraCloud.json").read_text())["$id"] == "twingrasp/CameraCloud/1"


def test_key_names_must_be_single_chunks():
    with pytest.raises(ValueError, match="single key chunk"):
        topics.CAMERA.key("p", vehicle="a/b")


def test_liveliness_keys_come_from_the_registry():
    key = topics.alive_key("tg/m1", "alpha")
    assert key == "tg/m1/alpha/alive"
    assert topics.alive_name(key, "tg/m1") == "alpha"
    assert topics.alive_name("tg/m1/alpha/state", "tg/m1") is None
    assert topics.alive_name("other/alpha/alive", "tg/m1") is None
    assert topics.alive_name("tg/m1/a/b/alive", "tg/m1") is None
    assert topics.alive_wildcard("tg/m1") == "tg/m1/*/alive"
    assert topics.mission_wildcard("tg/m1") == "tg/m1/**"


def test_an_unmarked_test_can_neither_start_a_process_nor_open_a_session():
    import zenoh

    with pytest.raises(pytest.fail.Exception, match=r"starts a process: mark it @pytest.mark.service"):
        subprocess.run([sys.executable, "-c", "pass"], check=False)
    with pytest.raises(pytest.fail.Exception, match=r"opens a Zenoh session: mark it @pytest.mark.service"):
        zenoh.open(zenoh.Config())
