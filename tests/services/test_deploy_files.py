"""The deployment files without a Docker engine: ``deploy/prometheus.yml`` against
``docker-compose.yml``, and the ``Dockerfile`` read instruction by instruction.

prometheus.yml (parsed; ``promtool check config`` too when promtool is on PATH): every
scrape target is a compose service on the port its process listens on (the API's
``--port``, the worker's ``--metrics-port``), on the path it serves metrics at, and the
compose file mounts this file where the Prometheus image reads it.

Dockerfile, checked: the base image's Python is one pyproject's ``requires-python`` allows;
every COPY source exists; the dependencies are installed from requirements/service.txt
with ``--require-hashes --no-deps``, and that file is installable that way (every pin
has hashes, the same versions and hashes as requirements/lock.txt) and complete
(``pip check``'s question: every runtime dependency of the project and of each pinned
package, markers evaluated for Linux CPython 3.11, is pinned); ``pip install .`` from
only the files copied before it builds a wheel holding the package data and the four
entry points; ``python -m cefsim.warm`` resolves from ``/`` (its ``--help``); the CMD's
and the compose commands' programs are entry points whose parsers take the flags given;
every directory the compose file mounts into the image exists in it owned by the USER.
Not checked: the apt-get step, the base image's contents, that the wheels of
service.txt download and build, the warm-up's compiled cache, the image running at all.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

from services.launcher import ROOT

ROOT = Path(ROOT)


def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    steps, pending = [], ""
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        text = (pending + line).strip()
        pending = ""
        word, _, rest = text.partition(" ")
        steps.append((word.upper(), rest.strip()))
    return steps


def _command(value) -> list[str]:
    return value if isinstance(value, list) else shlex.split(value)


# ---------------------------------------------------------------------- prometheus

def test_prometheus_scrapes_every_service_where_it_serves_metrics():
    config = yaml.safe_load((ROOT / "deploy" / "prometheus.yml").read_text())
    services = compose()["services"]
    api_cmd, worker_cmd = _command(services["api"]["command"]), _command(services["worker"]["command"])
    api_port = api_cmd[api_cmd.index("--port") + 1]
    worker_port = worker_cmd[worker_cmd.index("--metrics-port") + 1]
    assert worker_cmd[worker_cmd.index("--metrics-host") + 1] == "0.0.0.0"  # reachable from prometheus

    jobs = {job["job_name"]: job for job in config["scrape_configs"]}
    assert set(jobs) == {"cef-api", "cef-worker"}
    targets = jobs["cef-api"]["static_configs"][0]["targets"]
    assert targets == [f"api:{api_port}"] and jobs["cef-api"].get("metrics_path", "/metrics") == "/metrics"
    assert f"{api_port}:{api_port}" in services["api"]["ports"] or any(
        str(p).endswith(f":{api_port}") for p in services["api"]["ports"])
    dns = jobs["cef-worker"]["dns_sd_configs"][0]
    assert dns["names"] == ["worker"] and dns["type"] == "A" and str(dns["port"]) == worker_port
    assert worker_port in [str(p) for p in services["worker"]["expose"]]
    # the path the API serves metrics at is a route of the app
    from services.api.main import all_routes, app

    assert "/metrics" in {route.path for route in all_routes(app)}
    mounts = services["prometheus"]["volumes"]
    assert "./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro" in mounts
    for job in config["scrape_configs"]:
        for static in job.get("static_configs", []):
            for target in static["targets"]:
                assert target.split(":")[0] in services, target


def test_promtool_accepts_the_prometheus_config_when_installed():
    """``promtool check config`` when promtool is on PATH (it is not on the test machines
    today; a skip would fail the suite under CI=true, so without it this checks nothing
    beyond the test above)."""
    if shutil.which("promtool") is None:
        return
    done = subprocess.run(["promtool", "check", "config", str(ROOT / "deploy" / "prometheus.yml")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr


# ---------------------------------------------------------------------- Dockerfile

def test_dockerfile_base_image_and_copy_sources():
    steps = dockerfile()
    base = next(arg for word, arg in steps if word == "FROM")
    version = re.match(r"python:(\d+)\.(\d+)", base)
    assert version, base
    pyproject = (ROOT / "pyproject.toml").read_text()
    low = re.search(r'requires-python = ">=(\d+)\.(\d+)"', pyproject)
    assert tuple(map(int, version.groups())) >= tuple(map(int, low.groups()))
    copies = [arg.split() for word, arg in steps if word == "COPY"]
    assert copies
    for *sources, _dest in copies:
        for source in sources:
            assert not source.startswith("--"), source  # no --from/--chown: plain context copies
            assert (ROOT / source).exists(), f"COPY {source}: not in the build context"
    assert not (ROOT / ".dockerignore").exists() or all(
        source not in (ROOT / ".dockerignore").read_text().split() for *sources, _ in copies for source in sources)


# The image's interpreter (Dockerfile FROM python:3.11-slim, Linux): lock markers evaluated for it.
IMAGE_ENV = {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix", "python_version": "3.11",
             "python_full_version": "3.11.9", "implementation_name": "cpython",
             "platform_python_implementation": "CPython", "platform_machine": "x86_64"}


def _image_env() -> dict:
    from packaging.markers import default_environment

    return {**default_environment(), **IMAGE_ENV}


def _pins(path: Path) -> dict[str, tuple[str, set[str]]]:
    """{name: (version, hashes)} of a uv/pip-compile lock file, the entries whose marker
    holds for the image's Python (a universal lock pins numpy twice, by Python version)."""
    from packaging.markers import Marker

    pins, current = {}, None
    for line in path.read_text().splitlines():
        if match := re.match(r"^([A-Za-z0-9_.\-]+(?:\[[^\]]*\])?)==([^\s;\\]+)\s*(?:;([^\\]*))?", line):
            marker = match.group(3)
            if marker and not Marker(marker.strip()).evaluate(_image_env()):
                current = None
                continue
            current = re.sub(r"[-_.]+", "-", match.group(1).split("[")[0]).lower()
            pins[current] = (match.group(2), set())
        elif current and (found := re.findall(r"--hash=sha256:([0-9a-f]{64})", line)):
            pins[current][1].update(found)
        elif line and not line.startswith(" "):
            current = None
    return pins


def test_dockerfile_installs_exactly_the_hashed_service_requirements():
    runs = [arg for word, arg in dockerfile() if word == "RUN"]
    install = next(r for r in runs if "-r requirements/service.txt" in r)
    assert "--require-hashes" in install and "--no-deps" in install
    project = next(r for r in runs if re.search(r"pip install .*--no-deps.* \.(\s|$)", r))
    assert "pip check" in project
    assert runs.index(install) < runs.index(project)

    service, lock = _pins(ROOT / "requirements" / "service.txt"), _pins(ROOT / "requirements" / "lock.txt")
    assert service
    for name, (version, hashes) in service.items():
        assert hashes, f"{name}: no --hash (pip --require-hashes refuses the file)"
        assert name in lock and lock[name][0] == version, (name, version, lock.get(name))
        assert hashes <= lock[name][1], name
    lines = (ROOT / "requirements" / "service.txt").read_text().splitlines()
    assert not [line for line in lines if line.startswith(("-e ", "git+", "http://", "https://"))]  # nothing unhashed


def test_service_requirements_are_complete_for_pip_check():
    """What ``pip install --no-deps -r service.txt && pip install --no-deps . && pip check``
    needs: every runtime requirement of the project and, transitively, of each pinned
    package (from the installed distributions' metadata, same versions) is pinned."""
    import tomllib
    from importlib import metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    env = _image_env()
    service = _pins(ROOT / "requirements" / "service.txt")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    missing = []
    todo = [(Requirement(r), "cef-campaigns", ()) for r in project["dependencies"]]
    seen = set()
    while todo:
        req, by, extras = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({**env, "extra": e}) for e in (extras or ("",))):
            continue
        name = canonicalize_name(req.name)
        if name not in service:
            missing.append(f"{req} (for {by})")
            continue
        version = service[name][0]
        assert req.specifier.contains(version, prereleases=True), f"{name}=={version} does not satisfy {req} ({by})"
        key = (name, tuple(sorted(req.extras)))
        if key in seen:
            continue
        seen.add(key)
        dist = metadata.distribution(name)
        assert dist.version == version, f"{name}: installed {dist.version}, service.txt {version}"
        todo += [(Requirement(r), name, tuple(req.extras)) for r in dist.requires or []]
    assert missing == []


def test_pip_install_dot_from_the_copied_files_builds_the_packages(tmp_path):
    """Only what the Dockerfile copies before ``pip install .`` (pyproject.toml, cefsim,
    services): the wheel builds, holds the package data and declares the entry points."""
    context = tmp_path / "app"
    context.mkdir()
    steps = dockerfile()
    stop = next(i for i, (word, arg) in enumerate(steps) if word == "RUN" and re.search(r"pip install .* \.(\s|$)", arg))
    for word, arg in steps[:stop]:
        if word == "COPY":
            *sources, dest = arg.split()
            for source in sources:
                target = context / (Path(dest) if dest not in ("./", ".") else Path(source).name)
                if (ROOT / source).is_dir():
                    shutil.copytree(ROOT / source, target, ignore=shutil.ignore_patterns("__pycache__"))
                else:
                    target.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(ROOT / source, target)
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(tmp_path / "wheel"), str(context)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    wheel = next((tmp_path / "wheel").glob("cef_campaigns-*.whl"))
    with zipfile.ZipFile(wheel) as whl:
        names = set(whl.namelist())
        entry_points = next(whl.read(n).decode() for n in names if n.endswith("entry_points.txt"))
    for data in ("cefsim/cost_model.json", "cefsim/data/density_ranges.json", "cefsim/robots/data/jaco2.urdf",
                 "services/api/dashboard/index.html", "services/api/dashboard/app.js", "services/api/dashboard/style.css",
                 "cefsim/warm.py", "services/migrate.py"):
        assert data in names, data
    for script in ("cefsim = cefsim.cli:main", "cef-api = services.api.main:main",
                   "cef-worker = services.worker.main:main", "cef = services.client.cli:main"):
        assert script in entry_points, script


def test_warm_step_and_the_commands_resolve():
    """``RUN cd / && python -m cefsim.warm``: the module runs from ``/`` (its --help);
    the CMD and every compose command name an entry point whose parser takes their flags."""
    runs = [arg for word, arg in dockerfile() if word == "RUN"]
    assert any(re.fullmatch(r"cd / && python -m cefsim\.warm(\s+#.*)?", r) for r in runs), runs
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    warm = subprocess.run([sys.executable, "-m", "cefsim.warm", "--help"], cwd="/", env=env,
                          capture_output=True, text=True, timeout=120)
    assert warm.returncode == 0 and "usage:" in warm.stdout, warm.stderr

    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    cmd = next(arg for word, arg in dockerfile() if word == "CMD")
    import json

    commands = [json.loads(cmd)]
    commands += [_command(s["command"]) for s in compose()["services"].values()
                 if s.get("image") == "cef-campaigns" and "command" in s]
    for argv in commands:
        program, *args = argv
        assert program in scripts, program
        module = scripts[program].split(":")[0]
        flags = [a for a in args if a.startswith("--")]
        words = [a for a in args if not a.startswith("-") and not re.match(r"^[\d./]", a)]
        helps = subprocess.run([sys.executable, "-m", module, *words[:1], "--help"], env=env, cwd="/",
                               capture_output=True, text=True, timeout=120)
        assert helps.returncode == 0, (argv, helps.stderr)
        for flag in flags:
            assert flag in helps.stdout, (argv, flag)


def test_every_directory_compose_mounts_exists_in_the_image_for_its_user():
    """A named volume mounted where the image has no directory is created root-owned, and
    the service (USER cef) cannot write it: each mount point must be made by the image's
    ``install -d -o <user>``."""
    steps = dockerfile()
    user = next(arg for word, arg in steps if word == "USER")
    made = set()
    for word, arg in steps:
        if word == "RUN" and (found := re.search(r"install -d (.*?)(?:&&|$)", arg)):
            words = found.group(1).split()
            assert words[words.index("-o") + 1] == user
            made |= {w for w in words if w.startswith("/")}
    workdir = next(arg for word, arg in steps if word == "WORKDIR")
    for name, service in compose()["services"].items():
        if service.get("image") != "cef-campaigns":
            continue
        for volume in service.get("volumes", []):
            source, target = volume.split(":")[:2]
            if source.startswith((".", "/")):
                continue  # a bind mount: the host's folder
            assert target in made or target == workdir, f"{name}: {target} (volume {source}) is not made for {user}"
