"""The deployment description: a Docker Compose file parsed into frozen dataclasses.

``deploy/compose.yaml`` is the one description of a deployment.  Docker reads it
as is; ``mp up`` reads it with :func:`load` and runs the same services as local
processes.  Only the part of the Compose format that a local run needs is given
meaning here (``command``, ``entrypoint``, ``environment``, ``depends_on``,
``healthcheck``, ``restart``, ``stop_signal``, ``stop_grace_period``,
``profiles``, ``build``); the container-only fields (``volumes``, ``ports``, ...)
are accepted and ignored, and any other field is an error, so that a typo such as
``depend_on`` does not silently change the start order.

Variables are interpolated as Compose does: ``$VAR``, ``${VAR}``,
``${VAR:-default}`` (unset or empty), ``${VAR-default}`` (unset),
``${VAR:?message}`` / ``${VAR?message}`` (required), ``${VAR:+alt}`` /
``${VAR+alt}`` and ``$$`` for a literal ``$``; defaults may nest variables.
"""

from __future__ import annotations

import re
import shlex
import signal
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

CONDITIONS = ("service_started", "service_healthy", "service_completed_successfully")
RESTART_POLICIES = ("no", "on-failure", "always", "unless-stopped")

#: Compose service fields a local run gives meaning to.
_USED_FIELDS = frozenset({
    "command", "entrypoint", "environment", "depends_on", "healthcheck", "restart", "stop_signal",
    "stop_grace_period", "profiles", "build",
})
#: Compose service fields that only mean something to a container engine.
_CONTAINER_FIELDS = frozenset({
    "annotations", "attach", "blkio_config", "cap_add", "cap_drop", "cgroup", "cgroup_parent", "configs",
    "container_name", "cpu_count", "cpu_percent", "cpu_period", "cpu_quota", "cpu_rt_period",
    "cpu_rt_runtime", "cpu_shares", "cpus", "cpuset", "credential_spec", "deploy", "develop",
    "device_cgroup_rules", "devices",
    "dns", "dns_opt", "dns_search", "domainname", "env_file", "expose", "external_links", "extra_hosts",
    "gpus", "group_add", "hostname", "image", "init", "ipc", "isolation", "labels", "links", "logging",
    "mac_address", "mem_limit", "mem_reservation", "mem_swappiness", "memswap_limit", "network_mode",
    "networks", "oom_kill_disable", "oom_score_adj", "pid", "pids_limit", "platform", "ports", "privileged",
    "pull_policy", "read_only", "runtime", "scale", "secrets", "security_opt", "shm_size", "stdin_open",
    "storage_opt", "sysctls", "tmpfs", "tty", "ulimits", "user", "userns_mode", "uts", "volumes",
    "volumes_from", "working_dir",
})
_TOP_LEVEL = frozenset({"version", "name", "services", "networks", "volumes", "configs", "secrets"})
_HEALTH_FIELDS = frozenset({"test", "interval", "timeout", "retries", "start_period", "start_interval",
                            "disable"})
_SERVICE_NAME = re.compile(r"^[a-zA-Z0-9][a-zA-Z0-9_.-]*$")
_VAR_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DURATION_PART = re.compile(r"(\d+(?:\.\d+)?)(us|ms|s|m|h)")
_DURATION_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0}


class ComposeError(ValueError):
    """A compose file that cannot be run; the message names the file, service and field."""


@dataclass(frozen=True)
class Healthcheck:
    """How to tell that a service is up (Compose ``healthcheck``, Docker's defaults).

    Attributes:
        test: argv of the check (``CMD`` form; ``CMD-SHELL`` becomes ``/bin/sh -c ...``).
        interval_s: seconds between checks once the start period is over.
        timeout_s: seconds a single check may take before it counts as failed.
        retries: consecutive failures, after the start period, that make it unhealthy.
        start_period_s: seconds after start during which failures do not count.
        start_interval_s: seconds between checks during the start period.
    """
    test: tuple[str, ...]
    interval_s: float = 30.0
    timeout_s: float = 30.0
    retries: int = 3
    start_period_s: float = 0.0
    start_interval_s: float = 5.0


@dataclass(frozen=True)
class Dependency:
    """``depends_on`` entry: start only once ``service`` meets ``condition``."""
    service: str
    condition: str = "service_started"


@dataclass(frozen=True)
class Restart:
    """Restart policy; ``max_retries`` None means the launcher's own limit."""
    policy: str = "no"
    max_retries: int | None = None

    def wants_restart(self, exit_code: int) -> bool:
        if self.policy == "on-failure":
            return exit_code != 0
        return self.policy in ("always", "unless-stopped")


@dataclass(frozen=True)
class Service:
    """One service of the deployment.

    Attributes:
        name: Compose service name (also the log prefix).
        command: argv, entrypoint first (``python -m services.sim ...``).
        environment: (name, value) pairs, interpolated.
        depends_on: what must be up before this starts.
        healthcheck: None when the service has none (or it is disabled).
        restart: restart policy.
        stop_signal: signal name sent first when stopping.
        stop_grace_period_s: seconds to wait after ``stop_signal`` before SIGTERM.
        profiles: the service starts by default only when this is empty.
        build_context: build context relative to the compose file's folder, or None.
    """
    name: str
    command: tuple[str, ...]
    environment: tuple[tuple[str, str], ...] = ()
    depends_on: tuple[Dependency, ...] = ()
    healthcheck: Healthcheck | None = None
    restart: Restart = field(default_factory=Restart)
    stop_signal: str = "SIGINT"
    stop_grace_period_s: float = 10.0
    profiles: tuple[str, ...] = ()
    build_context: str | None = None

    @property
    def env(self) -> dict[str, str]:
        return dict(self.environment)


@dataclass(frozen=True)
class Project:
    """A parsed compose file.

    Attributes:
        path: the compose file.
        name: project name (top-level ``name`` or the file's folder name).
        services: every service, in a dependency-respecting (topological) order.
        warnings: interpolation warnings (variables unset without a default).
    """
    path: Path
    name: str
    services: tuple[Service, ...]
    warnings: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.services]

    def service(self, name: str) -> Service:
        for s in self.services:
            if s.name == name:
                return s
        raise ComposeError(f"{self.path}: no service {name!r} (services: {', '.join(self.names)})")

    def workdir(self) -> Path:
        """Folder local processes run in: the build context (where the image's code comes from)."""
        base = self.path.parent
        for s in self.services:
            if s.build_context:
                return (base / s.build_context).resolve()
        return base.resolve()

    def select(self, names: Iterable[str] = (), profiles: Iterable[str] = ()) -> list[Service]:
        """The services to run: ``names`` (or every default one) plus their dependencies, in order.

        Args:
            names: services asked for; empty means every service that has no profile
                or an active one.
            profiles: active profiles.
        """
        active = set(profiles)
        wanted = list(names) or [s.name for s in self.services if not s.profiles or active & set(s.profiles)]
        chosen: set[str] = set()
        stack = [self.service(n).name for n in wanted]
        while stack:
            name = stack.pop()
            if name not in chosen:
                chosen.add(name)
                stack.extend(d.service for d in self.service(name).depends_on)
        return [s for s in self.services if s.name in chosen]


# ------------------------------------------------------------------ interpolation


def _find_close(text: str, start: int) -> int:
    """Index of the ``}`` closing the ``${`` whose body starts at ``start`` (nesting aware)."""
    depth, i = 1, start
    while i < len(text):
        if text.startswith("${", i):
            depth, i = depth + 1, i + 2
            continue
        if text[i] == "}":
            depth -= 1
            if depth == 0:
                return i
        i += 1
    return -1


def _substitute(body: str, env: Mapping[str, str], where: str, warnings: list[str]) -> str:
    m = _VAR_NAME.match(body)
    if not m:
        raise ComposeError(f"{where}: invalid interpolation '${{{body}}}'")
    name, rest = m.group(0), body[m.end():]
    value = env.get(name)
    if not rest:
        if value is None:
            warnings.append(f"{where}: variable {name} is not set, using an empty string")
        return value or ""
    for op in (":-", ":?", ":+", "-", "?", "+"):
        if rest.startswith(op):
            arg = rest[len(op):]
            break
    else:
        raise ComposeError(f"{where}: invalid interpolation '${{{body}}}'")
    unset = value is None or (op.startswith(":") and value == "")
    if op.endswith("-"):
        return interpolate(arg, env, where, warnings) if unset else value
    if op.endswith("+"):
        return "" if unset else interpolate(arg, env, where, warnings)
    if unset:
        why = interpolate(arg, env, where, warnings) or "is required"
        raise ComposeError(f"{where}: required variable {name} is missing: {why}")
    return value


def interpolate(text: str, env: Mapping[str, str], where: str = "value",
                warnings: list[str] | None = None) -> str:
    """Compose variable interpolation of one string.

    Args:
        text: the raw string from the file.
        env: variables (usually ``os.environ`` plus the launcher's overrides).
        where: field path for error messages, e.g. ``services.sim.command[3]``.
        warnings: collects "not set" warnings when given.

    Raises:
        ComposeError: malformed ``${...}`` or a missing required variable.
    """
    warnings = [] if warnings is None else warnings
    out: list[str] = []
    i = 0
    while i < len(text):
        ch = text[i]
        if ch != "$":
            out.append(ch)
            i += 1
        elif text.startswith("$$", i):
            out.append("$")
            i += 2
        elif text.startswith("${", i):
            end = _find_close(text, i + 2)
            if end < 0:
                raise ComposeError(f"{where}: unterminated '${{' in {text!r}")
            out.append(_substitute(text[i + 2:end], env, where, warnings))
            i = end + 1
        else:
            m = _VAR_NAME.match(text, i + 1)
            if not m:
                out.append(ch)  # a lone '$' stays, as in Compose
                i += 1
                continue
            out.append(_substitute(m.group(0), env, where, warnings))
            i = m.end()
    return "".join(out)


def _interpolate_tree(node: Any, env: Mapping[str, str], where: str, warnings: list[str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, env, where, warnings)
    if isinstance(node, list):
        return [_interpolate_tree(v, env, f"{where}[{i}]", warnings) for i, v in enumerate(node)]
    if isinstance(node, dict):
        return {k: _interpolate_tree(v, env, f"{where}.{k}", warnings) for k, v in node.items()}
    return node


# ------------------------------------------------------------------ fields


def parse_duration(value: Any, where: str) -> float:
    """Compose duration (``1m30s``, ``500ms``, ``2s``; a bare number is seconds) to seconds."""
    if isinstance(value, bool):
        raise ComposeError(f"{where}: expected a duration such as '2s', got {value!r}")
    if isinstance(value, int | float):
        if value < 0:
            raise ComposeError(f"{where}: duration must not be negative, got {value!r}")
        return float(value)
    text = str(value).strip()
    parts = _DURATION_PART.findall(text)
    if not text or "".join(n + u for n, u in parts) != text:
        raise ComposeError(f"{where}: expected a duration such as '2s', '500ms' or '1m30s', got {value!r}")
    return sum(float(n) * _DURATION_UNIT_S[u] for n, u in parts)


def _argv(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        try:
            return tuple(shlex.split(value))
        except ValueError as e:
            raise ComposeError(f"{where}: cannot split {value!r}: {e}") from None
    if isinstance(value, list) and all(isinstance(v, str | int | float) and not isinstance(v, bool)
                                       for v in value):
        return tuple(str(v) for v in value)
    raise ComposeError(f"{where}: expected a list of strings or a string, got {value!r}")


def _scalar(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return str(value)
    raise ComposeError(f"{where}: expected a string or number, got {value!r}")


def _environment(value: Any, where: str, host: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
    """Mapping or ``KEY=value`` list; a key without value takes the host's value (or is dropped)."""
    pairs: list[tuple[str, str | None]] = []
    if isinstance(value, dict):
        pairs = [(str(k), None if v is None else _scalar(v, f"{where}.{k}")) for k, v in value.items()]
    elif isinstance(value, list):
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise ComposeError(f"{where}[{i}]: expected 'KEY=value', got {item!r}")
            key, eq, val = item.partition("=")
            pairs.append((key, val if eq else None))
    elif value is not None:
        raise ComposeError(f"{where}: expected a mapping or a list of 'KEY=value', got {value!r}")
    out = []
    for key, val in pairs:
        if not _VAR_NAME.fullmatch(key):
            raise ComposeError(f"{where}: invalid variable name {key!r}")
        if val is None:
            val = host.get(key)
        if val is not None:
            out.append((key, val))
    return tuple(out)


def _depends_on(value: Any, where: str) -> tuple[Dependency, ...]:
    if value is None:
        return ()
    if isinstance(value, list):
        if not all(isinstance(v, str) for v in value):
            raise ComposeError(f"{where}: expected a list of service names, got {value!r}")
        return tuple(Dependency(v) for v in value)
    if not isinstance(value, dict):
        raise ComposeError(f"{where}: expected a list or a mapping of service names, got {value!r}")
    deps = []
    for name, spec in value.items():
        spec = spec or {}
        if not isinstance(spec, dict):
            raise ComposeError(f"{where}.{name}: expected a mapping with 'condition', got {spec!r}")
        condition = spec.get("condition", "service_started")
        if condition not in CONDITIONS:
            raise ComposeError(f"{where}.{name}.condition: {condition!r} is not one of "
                               f"{', '.join(CONDITIONS)}")
        deps.append(Dependency(str(name), condition))
    return tuple(deps)


def _healthcheck(value: Any, where: str) -> Healthcheck | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ComposeError(f"{where}: expected a mapping, got {value!r}")
    unknown = set(value) - _HEALTH_FIELDS
    if unknown:
        raise ComposeError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    if value.get("disable"):
        return None
    test = value.get("test")
    if isinstance(test, str):
        argv: tuple[str, ...] = ("/bin/sh", "-c", test)
    elif isinstance(test, list) and test and all(isinstance(t, str) for t in test):
        kind, rest = test[0], tuple(test[1:])
        if kind == "NONE":
            return None
        if kind == "CMD" and rest:
            argv = rest
        elif kind == "CMD-SHELL" and len(rest) == 1:
            argv = ("/bin/sh", "-c", rest[0])
        else:
            raise ComposeError(f"{where}.test: expected ['CMD', prog, args...] or ['CMD-SHELL', 'cmd'], "
                               f"got {test!r}")
    else:
        raise ComposeError(f"{where}.test: missing or not a list of strings: {test!r}")
    retries = value.get("retries", 3)
    if not isinstance(retries, int) or isinstance(retries, bool) or retries < 1:
        raise ComposeError(f"{where}.retries: expected a positive integer, got {retries!r}")
    durations = {k: parse_duration(value[k], f"{where}.{k}")
                 for k in ("interval", "timeout", "start_period", "start_interval") if k in value}
    for k in ("interval", "timeout", "start_interval"):
        if durations.get(k) == 0:
            raise ComposeError(f"{where}.{k}: must be greater than 0")
    return Healthcheck(test=argv, retries=retries,
                       **{f"{k}_s": v for k, v in durations.items()})


def _restart(value: Any, where: str) -> Restart:
    if value is None:
        return Restart()
    text = "no" if value is False else str(value)
    policy, _, count = text.partition(":")
    if policy not in RESTART_POLICIES or (count and policy != "on-failure"):
        raise ComposeError(f"{where}: {value!r} is not one of no, always, unless-stopped, on-failure[:N]")
    if count and not (count.isdigit() and int(count) >= 0):
        raise ComposeError(f"{where}: restart count in {value!r} must be a non-negative integer")
    return Restart(policy, int(count) if count else None)


def _stop_signal(value: Any, where: str) -> str:
    if value is None:
        return "SIGINT"
    name = str(value).upper()
    name = name if name.startswith("SIG") else f"SIG{name}"
    if not isinstance(getattr(signal, name, None), signal.Signals):
        raise ComposeError(f"{where}: unknown signal {value!r}")
    return name


def _build_context(value: Any, where: str) -> str | None:
    if value is None:
        return None
    if isinstance(value, str):
        return value
    if isinstance(value, dict):
        return str(value.get("context", "."))
    raise ComposeError(f"{where}: expected a path or a mapping with 'context', got {value!r}")


def _service(name: str, raw: Any, where: str, host: Mapping[str, str]) -> Service:
    if not _SERVICE_NAME.match(name):
        raise ComposeError(f"{where}: invalid service name {name!r}")
    if not isinstance(raw, dict):
        raise ComposeError(f"{where}: expected a mapping of fields, got {raw!r}")
    unknown = {k for k in raw if not k.startswith("x-")} - _USED_FIELDS - _CONTAINER_FIELDS
    if unknown:
        raise ComposeError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    entry = _argv(raw["entrypoint"], f"{where}.entrypoint") if raw.get("entrypoint") else ()
    command = _argv(raw["command"], f"{where}.command") if raw.get("command") is not None else ()
    if not entry + command:
        raise ComposeError(f"{where}.command: missing (there is no image to take a default command from)")
    profiles = raw.get("profiles") or []
    if not isinstance(profiles, list) or not all(isinstance(p, str) for p in profiles):
        raise ComposeError(f"{where}.profiles: expected a list of names, got {profiles!r}")
    return Service(
        name=name,
        command=entry + command,
        environment=_environment(raw.get("environment"), f"{where}.environment", host),
        depends_on=_depends_on(raw.get("depends_on"), f"{where}.depends_on"),
        healthcheck=_healthcheck(raw.get("healthcheck"), f"{where}.healthcheck"),
        restart=_restart(raw.get("restart"), f"{where}.restart"),
        stop_signal=_stop_signal(raw.get("stop_signal"), f"{where}.stop_signal"),
        stop_grace_period_s=parse_duration(raw.get("stop_grace_period", "10s"), f"{where}.stop_grace_period"),
        profiles=tuple(profiles),
        build_context=_build_context(raw.get("build"), f"{where}.build"),
    )


# ------------------------------------------------------------------ validation and order


def _check_dependencies(services: Mapping[str, Service], origin: str) -> None:
    for s in services.values():
        for d in s.depends_on:
            where = f"{origin}: services.{s.name}.depends_on.{d.service}"
            if d.service not in services:
                raise ComposeError(f"{where}: unknown service (services: {', '.join(services)})")
            if d.service == s.name:
                raise ComposeError(f"{where}: a service cannot depend on itself")
            if d.condition == "service_healthy" and services[d.service].healthcheck is None:
                raise ComposeError(f"{where}: condition service_healthy, but service {d.service!r} "
                                   f"has no healthcheck")


def _find_cycle(services: Mapping[str, Service], remaining: set[str]) -> list[str]:
    """A dependency cycle among ``remaining`` (every one of them is on or leads to a cycle)."""
    path: list[str] = []
    node = min(remaining)
    while node not in path:
        path.append(node)
        node = min(d.service for d in services[node].depends_on if d.service in remaining)
    return path[path.index(node):] + [node]


def topological_order(services: Mapping[str, Service], origin: str = "compose") -> list[Service]:
    """Services ordered so that each comes after what it depends on (file order among equals).

    Raises:
        ComposeError: a dependency cycle, naming the services on it.
    """
    indegree = {n: len({d.service for d in s.depends_on}) for n, s in services.items()}
    order: list[Service] = []
    ready = [n for n in services if indegree[n] == 0]
    while ready:
        name = ready.pop(0)
        order.append(services[name])
        for other, s in services.items():
            if name in {d.service for d in s.depends_on}:
                indegree[other] -= 1
                if indegree[other] == 0:
                    ready.append(other)
    if len(order) < len(services):
        cycle = _find_cycle(services, {n for n in services if indegree[n] > 0})
        raise ComposeError(f"{origin}: services.{cycle[0]}.depends_on: dependency cycle "
                           f"{' -> '.join(cycle)}")
    return order


def parse(data: Any, path: Path | str = "compose.yaml", env: Mapping[str, str] | None = None) -> Project:
    """Build a :class:`Project` from the YAML tree of a compose file.

    Args:
        data: the loaded YAML (a mapping with ``services``).
        path: where it came from (error messages, relative build contexts).
        env: interpolation variables; ``{}`` when None.

    Raises:
        ComposeError: anything that would keep the deployment from running.
    """
    path = Path(path)
    env = {} if env is None else dict(env)
    origin = str(path)
    if not isinstance(data, dict):
        raise ComposeError(f"{origin}: expected a mapping at the top level, got {type(data).__name__}")
    unknown = {k for k in data if not str(k).startswith("x-")} - _TOP_LEVEL
    if unknown:
        raise ComposeError(f"{origin}: unknown top-level field(s) {', '.join(sorted(map(str, unknown)))}")
    raw_services = data.get("services")
    if not isinstance(raw_services, dict) or not raw_services:
        raise ComposeError(f"{origin}: services: missing or empty")
    warnings: list[str] = []
    services: dict[str, Service] = {}
    for name, raw in raw_services.items():
        where = f"services.{name}"
        raw = _interpolate_tree(raw, env, f"{origin}: {where}", warnings)
        services[str(name)] = _service(str(name), raw, f"{origin}: {where}", env)
    _check_dependencies(services, origin)
    name = interpolate(str(data.get("name") or path.resolve().parent.name), env, f"{origin}: name", warnings)
    return Project(path=path, name=name, services=tuple(topological_order(services, origin)),
                   warnings=tuple(warnings))


def load(path: Path | str, env: Mapping[str, str] | None = None) -> Project:
    """Read and parse a compose file (see :func:`parse`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ComposeError(f"{path}: cannot read: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ComposeError(f"{path}: not valid YAML: {e}") from None
    return parse(data, path, env)
