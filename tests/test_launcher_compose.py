"""Compose parsing, interpolation and validation (services/launcher/compose.py), and the launcher's
endpoint and argv helpers.  No processes: these read files and data only."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from services.launcher import compose
from services.launcher.compose import ComposeError, Dependency, interpolate, parse_duration
from services.launcher.supervisor import loopback_endpoint, resolve_argv, rewrite_connect, router_endpoint

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy" / "compose.yaml"
DEPLOY_ALIVE_NAMES = ("router", "sim", "arm-right", "arm-left", "hand-right", "hand-left", "recorder",
                      "executor-right", "executor-left", "broker", "perception")
DURATION_TOL_S = 1e-9


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "compose.yaml"
    path.write_text(textwrap.dedent(text))
    return path


# ------------------------------------------------------------------ the deployment's own file


def test_deploy_compose_describes_the_cell():
    project = compose.load(DEPLOY, {})
    names = project.names
    assert set(names) == set(DEPLOY_ALIVE_NAMES)
    assert names[0] == "router"
    for driver in ("arm-right", "arm-left", "hand-right", "hand-left"):
        assert names.index("sim") < names.index(driver)
        deps = project.service(driver).depends_on
        assert Dependency("sim", "service_healthy") in deps
        assert Dependency("router", "service_healthy") in deps
    for s in project.services:
        assert s.command[:3] == ("python", "-m", f"services.{s.name.split('-')[0]}")
        assert s.healthcheck is not None and s.healthcheck.test == ("mp", "ps", "--alive", s.name)
        assert s.restart.policy == "on-failure"
        assert s.build_context == ".."
        assert s.env["MP_CELL"] == "cell0"
        if s.name != "router":
            assert s.env["MP_CONNECT"] == "tcp/router:7447"
            assert Dependency("router", "service_healthy") in s.depends_on
    assert project.workdir() == REPO
    assert router_endpoint(list(project.services)) == "tcp/127.0.0.1:7447"


def test_deploy_compose_clock_and_overrides_come_from_the_environment():
    def clock_of(env, service="arm-left"):
        argv = compose.load(DEPLOY, env).service(service).command
        return argv[argv.index("--clock") + 1]

    assert clock_of({}) == "realtime"
    assert clock_of({"MP_CLOCK": "lockstep"}) == "lockstep"
    assert clock_of({"MP_CLOCK": "lockstep"}, "sim") == "lockstep"
    project = compose.load(DEPLOY, {"MP_CELL": "cell7", "MP_CONNECT": "tcp/10.0.0.2:7447",
                                    "MP_ROUTER_PORT": "7500"})
    assert project.service("hand-right").env == {"MP_CELL": "cell7", "MP_CONNECT": "tcp/10.0.0.2:7447"}
    assert router_endpoint(list(project.services)) == "tcp/127.0.0.1:7500"


def test_deploy_compose_is_plain_compose_yaml():
    """Docker reads the file too: the build section and the healthcheck form are Compose's own."""
    raw = yaml.safe_load(DEPLOY.read_text())
    for name in DEPLOY_ALIVE_NAMES:
        svc = raw["services"][name]
        assert (svc["build"]["context"], svc["build"]["dockerfile"]) == ("..", "deploy/Dockerfile")
        assert svc["healthcheck"]["test"] == ["CMD", "mp", "ps", "--alive", name]
        assert isinstance(svc["command"], list)


# ------------------------------------------------------------------ interpolation


@pytest.mark.parametrize("text, env, expected", [
    ("${A}", {"A": "x"}, "x"),
    ("$A/$B", {"A": "x", "B": "y"}, "x/y"),
    ("${A:-d}", {}, "d"),
    ("${A:-d}", {"A": ""}, "d"),
    ("${A-d}", {"A": ""}, ""),
    ("${A-d}", {}, "d"),
    ("${A:+alt}", {"A": "x"}, "alt"),
    ("${A:+alt}", {"A": ""}, ""),
    ("${A+alt}", {"A": ""}, "alt"),
    ("${A:-${B:-deep}}", {}, "deep"),
    ("${A:-${B}}", {"B": "b"}, "b"),
    ("tcp/0.0.0.0:${PORT:-7447}", {"PORT": "7500"}, "tcp/0.0.0.0:7500"),
    ("$$HOME and $$", {"HOME": "/root"}, "$HOME and $"),
    ("cost: 5$", {}, "cost: 5$"),
])
def test_interpolate(text, env, expected):
    assert interpolate(text, env) == expected


def test_interpolate_warns_about_unset_variables():
    warnings: list[str] = []
    assert interpolate("a${MISSING}b", {}, "services.x.command[1]", warnings) == "ab"
    assert len(warnings) == 1 and "MISSING" in warnings[0] and "services.x.command[1]" in warnings[0]


@pytest.mark.parametrize("text, message", [
    ("${NEED:?set NEED please}", "required variable NEED is missing: set NEED please"),
    ("${NEED?}", "required variable NEED is missing: is required"),
    ("${NEED", "unterminated"),
    ("${1BAD}", "invalid interpolation"),
    ("${A:x}", "invalid interpolation"),
])
def test_interpolation_errors_name_the_field(text, message):
    with pytest.raises(ComposeError, match="services.x.command") as e:
        interpolate(text, {}, "services.x.command")
    assert message in str(e.value)


def test_interpolation_applies_to_every_field_of_a_service(tmp_path):
    path = write(tmp_path, """
        services:
          a:
            command: "python -m services.a --rate ${RATE:-10}"
            environment: ["MP_CELL=${CELL}", FROM_HOST]
            healthcheck: {test: [CMD, mp, ps, --alive, a], interval: "${EVERY:-2s}"}
            restart: ${POLICY:-no}
    """)
    p = compose.load(path, {"CELL": "c1", "EVERY": "500ms", "POLICY": "on-failure:4", "FROM_HOST": "h"})
    a = p.service("a")
    assert a.command == ("python", "-m", "services.a", "--rate", "10")
    assert a.env == {"MP_CELL": "c1", "FROM_HOST": "h"}
    assert a.healthcheck.interval_s == pytest.approx(0.5, abs=DURATION_TOL_S)
    assert (a.restart.policy, a.restart.max_retries) == ("on-failure", 4)
    p = compose.load(path, {})
    assert p.service("a").env == {"MP_CELL": ""}  # unset FROM_HOST is dropped, as in Compose
    assert any("CELL" in w for w in p.warnings)


# ------------------------------------------------------------------ validation


def test_cycle_is_an_error_naming_the_services(tmp_path):
    path = write(tmp_path, """
        services:
          a: {command: [x], depends_on: [c]}
          b: {command: [x], depends_on: [a]}
          c: {command: [x], depends_on: [b]}
          d: {command: [x]}
    """)
    with pytest.raises(ComposeError, match=r"depends_on: dependency cycle a -> c -> b -> a"):
        compose.load(path)


def test_self_dependency_is_an_error(tmp_path):
    path = write(tmp_path, "services:\n  a: {command: [x], depends_on: [a]}\n")
    with pytest.raises(ComposeError, match=r"services\.a\.depends_on\.a: a service cannot depend on itself"):
        compose.load(path)


def test_unknown_dependency_names_service_and_field(tmp_path):
    path = write(tmp_path, """
        services:
          router: {command: [x]}
          sim: {command: [x], depends_on: {routr: {condition: service_started}}}
    """)
    with pytest.raises(ComposeError, match=r"services\.sim\.depends_on\.routr: unknown service"):
        compose.load(path)


@pytest.mark.parametrize("service, field_path, message", [
    ("{environment: {A: b}}", "services.a.command", "missing"),
    ("{command: [x], depend_on: [b]}", "services.a", "unknown field(s) depend_on"),
    ("{command: [x], restart: sometimes}", "services.a.restart", "'sometimes' is not one of"),
    ("{command: [x], restart: 'always:3'}", "services.a.restart", "is not one of"),
    ("{command: [x], stop_signal: SIGNOPE}", "services.a.stop_signal", "unknown signal"),
    ("{command: [x], stop_grace_period: soon}", "services.a.stop_grace_period", "expected a duration"),
    ("{command: [x], healthcheck: {test: [CMD]}}", "services.a.healthcheck.test", "expected ['CMD'"),
    ("{command: [x], healthcheck: {test: [CMD, y], retries: 0}}", "services.a.healthcheck.retries",
     "positive integer"),
    ("{command: [x], healthcheck: {test: [CMD, y], interval: 0s}}", "services.a.healthcheck.interval",
     "greater than 0"),
    ("{command: [x], healthcheck: {test: [CMD, y], tests: 1}}", "services.a.healthcheck",
     "unknown field(s) tests"),
    ("{command: [x], depends_on: {b: {condition: service_ready}}}", "services.a.depends_on.b.condition",
     "'service_ready' is not one of"),
    ("{command: [x], environment: {1A: b}}", "services.a.environment", "invalid variable name"),
    ("{command: [x, {y: 1}]}", "services.a.command", "expected a list of strings"),
    ("{command: [x], depends_on: {b: {condition: service_healthy}}}", "services.a.depends_on.b",
     "service 'b' has no healthcheck"),
])
def test_invalid_fields_are_errors_naming_service_and_field(tmp_path, service, field_path, message):
    path = write(tmp_path, f"services:\n  a: {service}\n  b: {{command: [x]}}\n")
    with pytest.raises(ComposeError) as e:
        compose.load(path)
    assert f"{path}: {field_path}" in str(e.value)
    assert message in str(e.value)


@pytest.mark.parametrize("text, message", [
    ("services: {}\n", "services: missing or empty"),
    ("- a\n", "expected a mapping at the top level"),
    ("servces: {a: {command: [x]}}\n", "unknown top-level field(s) servces"),
    ("services: {a: [x]}\n", "services.a: expected a mapping of fields"),
    ("services: {'a b': {command: [x]}}\n", "invalid service name 'a b'"),
    ("services: {a: {command: [x]\n", "not valid YAML"),
])
def test_malformed_files_are_errors(tmp_path, text, message):
    with pytest.raises(ComposeError, match="compose.yaml") as e:
        compose.load(write(tmp_path, text))
    assert message in str(e.value)


def test_missing_file_is_an_error(tmp_path):
    with pytest.raises(ComposeError, match="cannot read"):
        compose.load(tmp_path / "nope.yaml")


# ------------------------------------------------------------------ order, selection, fields


def test_topological_order_keeps_file_order_among_equals(tmp_path):
    path = write(tmp_path, """
        services:
          drivers: {command: [x], depends_on: [sim]}
          tool: {command: [x]}
          sim: {command: [x], depends_on: [router]}
          router: {command: [x]}
          both: {command: [x], depends_on: [drivers, tool]}
    """)
    assert compose.load(path).names == ["tool", "router", "sim", "drivers", "both"]


def test_select_adds_dependencies_and_honours_profiles(tmp_path):
    path = write(tmp_path, """
        services:
          router: {command: [x]}
          sim: {command: [x], depends_on: [router]}
          arm: {command: [x], depends_on: [sim]}
          viewer: {command: [x], depends_on: [sim], profiles: [debug]}
    """)
    p = compose.load(path)
    assert [s.name for s in p.select(["arm"])] == ["router", "sim", "arm"]
    assert [s.name for s in p.select()] == ["router", "sim", "arm"]
    assert [s.name for s in p.select(profiles=["debug"])] == ["router", "sim", "arm", "viewer"]
    assert [s.name for s in p.select(["viewer"])] == ["router", "sim", "viewer"]
    with pytest.raises(ComposeError, match="no service 'arms'"):
        p.select(["arms"])


def test_healthcheck_forms_and_defaults(tmp_path):
    path = write(tmp_path, """
        services:
          a: {command: [x], healthcheck: {test: "mp ps --alive a"}}
          b: {command: [x], healthcheck: {test: [CMD-SHELL, "mp ps --alive b"], start_period: 1m30s}}
          c: {command: [x], healthcheck: {test: [NONE]}}
          d: {command: [x], healthcheck: {test: [CMD, mp], disable: true}}
          e: {command: [x], entrypoint: [python, -m], stop_signal: TERM}
    """)
    p = compose.load(path)
    a, b = p.service("a").healthcheck, p.service("b").healthcheck
    assert a.test == ("/bin/sh", "-c", "mp ps --alive a")
    assert (a.interval_s, a.timeout_s, a.retries, a.start_period_s) == (30.0, 30.0, 3, 0.0)
    assert b.test == ("/bin/sh", "-c", "mp ps --alive b")
    assert b.start_period_s == pytest.approx(90.0, abs=DURATION_TOL_S)
    assert p.service("c").healthcheck is None and p.service("d").healthcheck is None
    e = p.service("e")
    assert e.command == ("python", "-m", "x") and e.stop_signal == "SIGTERM"
    assert e.restart.policy == "no" and e.stop_grace_period_s == 10.0


@pytest.mark.parametrize("value, seconds", [("2s", 2.0), ("500ms", 0.5), ("1m30s", 90.0), ("1h", 3600.0),
                                            ("250us", 250e-6), (3, 3.0), ("1.5s", 1.5)])
def test_parse_duration(value, seconds):
    assert parse_duration(value, "f") == pytest.approx(seconds, abs=DURATION_TOL_S)


@pytest.mark.parametrize("value", ["", "2", "2 s", "s", "-1s", -1, True, "1d"])
def test_parse_duration_rejects(value):
    with pytest.raises(ComposeError, match="f:"):
        parse_duration(value, "f")


def test_restart_policy_decisions():
    on_failure = compose.Restart("on-failure")
    assert on_failure.wants_restart(3) and not on_failure.wants_restart(0)
    assert compose.Restart("always").wants_restart(0)
    assert not compose.Restart("no").wants_restart(1)


# ------------------------------------------------------------------ endpoints and argv


@pytest.mark.parametrize("listen, expected", [
    ("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447"),
    ("tcp/[::]:7500", "tcp/127.0.0.1:7500"),
    ("tcp/127.0.0.1:17000", "tcp/127.0.0.1:17000"),
    ("tcp/192.168.1.4:7447,udp/0.0.0.0:7448", "tcp/192.168.1.4:7447"),
])
def test_loopback_endpoint(listen, expected):
    assert loopback_endpoint(listen) == expected


def test_loopback_endpoint_rejects_garbage():
    with pytest.raises(ValueError, match="no 'proto/host:port' endpoint"):
        loopback_endpoint("router")


def test_rewrite_connect_only_touches_service_hosts():
    hosts = {"router": "tcp/127.0.0.1:17001", "sim": ""}
    assert rewrite_connect("tcp/router:7447", hosts) == "tcp/127.0.0.1:17001"
    assert rewrite_connect("tcp/sim:7448,tcp/10.0.0.2:7447", hosts) == "tcp/127.0.0.1:7448,tcp/10.0.0.2:7447"
    assert rewrite_connect("tcp/routerx:7447", hosts) == "tcp/routerx:7447"


def test_resolve_argv_uses_this_interpreter_and_its_mp(tmp_path):
    (tmp_path / "mp").write_text("")
    assert resolve_argv(("python", "-m", "x"), tmp_path) == [sys.executable, "-m", "x"]
    assert resolve_argv(("python3.11", "y.py"), tmp_path) == [sys.executable, "y.py"]
    assert resolve_argv(("mp", "ps"), tmp_path) == [str(tmp_path / "mp"), "ps"]
    assert resolve_argv(("sh", "-c", "python"), tmp_path) == ["sh", "-c", "python"]
