"""The package outside its clone: the wheel's contents, every config the docs name read from the package, and the
wheel built, installed into a fresh venv and run from a folder outside the repository, as the image installs it.

The install runs `cluster/install.sh`, the image's own install step, on the image's build context (what
.dockerignore lets through). The fresh venv gets the package's dependencies, their closure as this environment
holds them, through a path file instead of from the index, so the install takes seconds; pip then finds them
installed and installs the wheel alone, as it would over an index's copies of the same pinned versions.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

from distributed_irl.config import builtin_configs, config_path, load_config, shipped
from distributed_irl.runtime.sweeps.config import load_sweep_config

REPO = Path(__file__).resolve().parents[1]
PAGES = ["README.md", *sorted(str(p.relative_to(REPO)) for p in (REPO / "docs").glob("*.md")), "cluster/README.md"]


def _tracked(folder: str) -> list[str]:
    names = subprocess.run(["git", "ls-files", folder], cwd=REPO, capture_output=True, text=True, check=True)
    return sorted(names.stdout.split())


def _package_data() -> list[str]:
    """The package-data patterns of pyproject.toml (the files the wheel carries besides modules)."""
    text = (REPO / "pyproject.toml").read_text()
    section = re.search(r"^\[tool\.setuptools\.package-data\]\ndistributed_irl = \[(.*?)\]", text, re.M)
    assert section is not None
    return re.findall(r'"([^"]+)"', section[1])


def test_the_wheel_carries_every_shipped_config_and_ucy_file() -> None:
    """Each tracked file under configs/ and data/ucy/ (the data's credits included) matches a package-data
    pattern, and the package reads it under the name the clone gives it."""
    package = REPO / "distributed_irl"
    carried = {str(path.relative_to(package)) for pattern in _package_data() for path in package.glob(pattern)}
    tracked = _tracked("configs") + _tracked("data/ucy")
    assert "data/ucy/README.md" in tracked and "configs/quickstart.yaml" in tracked
    assert sorted(set(tracked) - carried) == []
    for name in tracked:
        copy = shipped(name)
        assert copy is not None and copy.read_bytes() == (REPO / name).read_bytes()
    assert builtin_configs() == sorted(Path(name).stem for name in _tracked("configs") if name.count("/") == 1)


def _configs_named(pages: list[str]) -> set[str]:
    return {
        name for page in pages for name in re.findall(r"--config (configs/[\w./-]+\.yaml)", (REPO / page).read_text())
    } | {
        name
        for yaml_file in ("cluster/rayjob.yaml",)
        for name in re.findall(r"--config ([\w./-]+)", (REPO / yaml_file).read_text())
    }


def test_every_config_a_page_names_loads_outside_the_clone(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """From a folder that is not a clone, each `--config` the README, the docs and the cluster files name is read
    from the package (its path as the clone names it, or a built-in name), and so are its UCY files; the cache goes
    to the per-user folder."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    named = _configs_named(PAGES)
    assert {"configs/quickstart.yaml", "configs/replayirl.yaml", "configs/sweeps/replayirl_laptop.yaml"} <= named
    for name in sorted(named):
        if name.startswith("configs/sweeps/"):
            assert load_sweep_config(name).base_cfg.train.iterations > 0
            continue
        cfg = load_config(name)
        assert Path(cfg.data.ucy_dir) == shipped("data/ucy")
        assert Path(cfg.data.cache_dir) == tmp_path / "xdg" / "distributed-irl"
    assert config_path("quickstart") == shipped("configs/quickstart.yaml")
    assert config_path("replayirl_laptop", "configs/sweeps") == shipped("configs/sweeps/replayirl_laptop.yaml")
    (tmp_path / "mine.yaml").write_text("defaults: quickstart\ntrain:\n  iterations: 7\n")
    assert load_config("mine.yaml").train.iterations == 7  # a config of one's own extends a built-in one
    assert load_config("mine.yaml").sac.batch_size == 256


def test_in_a_clone_the_paths_stay_the_clones(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)
    data = load_config("configs/quickstart.yaml").data
    assert (data.ucy_dir, data.cache_dir) == ("data/ucy", "data/cache")


@pytest.mark.parametrize("name", ["no_such_config", "configs/no_such.yaml", "quickstart.yml"])
def test_an_unknown_config_is_one_line_listing_the_built_in_ones(name: str, tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "distributed_irl.cli", "train", "--config", name, f"train.runs_dir={tmp_path}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"distributed-irl: error: {name}: no such file, nor a built-in config ({', '.join(builtin_configs())})"
    ]
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- the image's files agree


def _dockerfile() -> str:
    return (REPO / "cluster" / "Dockerfile").read_text()


def _pinned(name: str) -> str:
    match = re.search(rf"^{name}==(\S+)$", (REPO / "constraints.txt").read_text(), re.M)
    assert match is not None
    return match[1]


def _project() -> tuple[str, dict[str, str]]:
    text = (REPO / "pyproject.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', text, re.M)
    scripts = re.search(r"^\[project\.scripts\]\n(.*?)\n\n", text, re.M | re.S)
    assert version is not None and scripts is not None
    return version[1], dict(re.findall(r'^([\w-]+) = "([^"]+)"', scripts[1], re.M))


def test_the_dockerfile_and_the_cluster_files_agree() -> None:
    """The Ray version (the pin, the base image, KubeRay's rayVersion), the image's name (the Makefile's, each
    YAML's, tagged with the package's version), the torch pin, the install step (the wheel test's script, on a
    context that holds the wheel's sources) and the jobs' entry point (a console script of the package, whose
    arguments parse, on a config the wheel carries)."""
    from distributed_irl.cli import build_parser

    ray_version, (version, scripts) = _pinned("ray"), _project()
    dockerfile = _dockerfile()
    base = re.search(r"^ARG RAY_IMAGE=rayproject/ray:(\S+)-py(\d)(\d+)$", dockerfile, re.M)
    assert base is not None and base[1] == ray_version
    assert (int(base[2]), int(base[3])) >= (3, 10)  # a Python the package supports (its wheel is pure Python)
    assert re.search(r"^FROM \$\{RAY_IMAGE\}$", dockerfile, re.M)
    assert re.search(rf"--index-url \"\$\{{TORCH_INDEX\}}\" torch=={re.escape(_pinned('torch'))}$", dockerfile, re.M)
    assert re.search(r"^RUN sh /tmp/src/cluster/install\.sh /tmp/src python", dockerfile, re.M)
    assert "ENTRYPOINT" not in dockerfile  # KubeRay and the cluster launcher start Ray in it themselves
    context = [line[1:] for line in (REPO / ".dockerignore").read_text().splitlines() if line.startswith("!")]
    assert {"pyproject.toml", "README.md", "constraints.txt", "cluster/install.sh", "distributed_irl"} <= set(context)
    assert {"configs", "data/ucy"} <= set(context)  # what the package's links point at

    makefile = (REPO / "Makefile").read_text()
    image = re.search(r"^IMAGE \?= (\S+)$", makefile, re.M)
    assert image is not None and image[1].endswith(f"/distributed-irl:{version}")
    assert re.search(r"^RAY_IMAGE \?= rayproject/ray:" + re.escape(ray_version) + r"-py\d+$", makefile, re.M)
    job = yaml.safe_load((REPO / "cluster" / "rayjob.yaml").read_text())
    spec = job["spec"]["rayClusterSpec"]
    assert spec["rayVersion"] == ray_version
    groups = [spec["headGroupSpec"], *spec["workerGroupSpecs"]]
    assert {c["image"] for g in groups for c in g["template"]["spec"]["containers"]} == {image[1]}
    launcher = yaml.safe_load((REPO / "cluster" / "ray-cluster.yaml").read_text())
    assert launcher["docker"]["image"] == image[1]
    readme = (REPO / "cluster" / "README.md").read_text()
    assert f"make image IMAGE={image[1]}" in readme and f"docker push {image[1]}" in readme

    command, *args = job["spec"]["entrypoint"].split()
    assert scripts.get(command) == "distributed_irl.cli:main"
    parsed = build_parser().parse_args(args)
    assert parsed.mode == "cluster" and config_path(parsed.config) == shipped(f"configs/{parsed.config}.yaml")


# --------------------------------------------------------------------------- the wheel, installed and run


def _build_context(dest: Path) -> Path:
    """The image's build context (the paths .dockerignore lets through), copied as Docker copies it (links kept)."""
    for line in (REPO / ".dockerignore").read_text().splitlines():
        if not line.startswith("!"):
            continue
        source, target = REPO / line[1:], dest / line[1:]
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(source, target)
    return dest


def _dependencies(dest: Path) -> Path:
    """Links, in `dest`, to the files of every distribution the package needs (`distributed-irl[deploy]`'s
    requirements, with their extras and markers, and theirs in turn) as this environment has them installed."""
    from importlib import metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    todo, seen, needed = [Requirement("distributed-irl[deploy]")], set(), {}
    while todo:
        requirement = todo.pop()
        dist = metadata.distribution(requirement.name)
        name = canonicalize_name(requirement.name)
        needed[name] = dist
        for extra in {"", *requirement.extras}:
            if (name, extra) in seen:
                continue
            seen.add((name, extra))
            for text in dist.requires or []:
                sub = Requirement(text)
                if sub.marker is None or sub.marker.evaluate({"extra": extra}):
                    todo.append(sub)
    del needed["distributed-irl"]
    dest.mkdir()
    for dist in needed.values():
        assert dist.files is not None, f"{dist.metadata['Name']}: no RECORD to link its files from"
        root = Path(str(dist.locate_file("")))
        for top in {Path(str(f)).parts[0] for f in dist.files if not str(f).startswith("..")}:
            if top != "__pycache__" and not top.endswith(".pth") and not (dest / top).exists():
                (dest / top).symlink_to(root / top)
    return dest


def _run(command: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> str:
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{command}: {result.stderr[-3000:]}"
    return result.stdout


TINY = [
    "sac.hidden_sizes=[32,32]",
    "sac.batch_size=32",
    "irl.hidden_sizes=[16,16]",
    "irl.num_expert_episodes=2",
    "irl.num_agent_episodes=2",
    "env.max_steps=60",
    "train.warmup_steps=100",
    "train.num_envs=1",
    "train.sac_every=1",
    "train.reward_every=3",
    "train.iterations=200",
    "train.log_every=100",
    "train.checkpoint_every=200",
    "runtime.pin_sac_learner=false",
    "runtime.num_cpus=2",
    "runtime.worker_cpus=0.25",
    "runtime.reward_cpus=0.25",
]


@pytest.mark.slow
@pytest.mark.ray
def test_the_wheel_installs_and_runs_outside_the_clone(tmp_path: Path) -> None:
    """Build the wheel and install it into a fresh venv with the image's step, then, from a folder outside the
    repository: prepare the data and the demonstrations (into the per-user cache), train in serial and in local
    mode, evaluate every pedestrian of students003 and export the policy."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp_path, {}))
    (Path(str(site).strip()) / "dependencies.pth").write_text(f"{_dependencies(tmp_path / 'deps')}\n")
    context = _build_context(tmp_path / "context")
    _run(["sh", str(context / "cluster" / "install.sh"), str(context), str(python)], tmp_path, dict(os.environ))
    _run([str(python), "-m", "pip", "check"], tmp_path, dict(os.environ))

    work = tmp_path / "work"
    work.mkdir()
    scratch = tempfile.mkdtemp(prefix="whl-")  # Ray's session: a short path, its sockets' limit is 108 bytes
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "xdg"), "TMPDIR": scratch}
    env.pop("PYTHONPATH", None)
    cli = str(venv / "bin" / "distributed-irl")
    try:
        where = _run([str(python), "-c", "import distributed_irl as d; print(d.__file__)"], work, env)
        assert Path(where.strip()).is_relative_to(venv)  # the wheel's copy, not the clone's
        scenes = json.loads(_run([cli, "data", "prepare", "--json"], work, env))
        cache = tmp_path / "xdg" / "distributed-irl"
        names = ["students001", "students003", "zara", "zara01", "zara02", "zara03"]
        assert [s["scene"] for s in scenes] == names
        assert len(list((cache / "scenes").glob("*.parquet"))) == len(names)
        (demos,) = json.loads(_run([cli, "data", "demos", "--scene", "students001", "--json"], work, env))
        assert demos["episodes"] > 0 and Path(demos["path"]).is_relative_to(cache)

        serial = json.loads(
            _run(
                [cli, "train", "--config", "quickstart", "--mode", "serial", "--json", *TINY, "train.name=s"], work, env
            )
        )
        local_args = ["--config", "configs/quickstart.yaml", "--mode", "local", "--json", *TINY, "train.name=l"]
        local = json.loads(_run([cli, "train", *local_args], work, env))
        assert (serial["iteration"], local["iteration"]) == (200, 200)
        assert Path(serial["run_dir"]) == Path("runs/s") and (work / "runs" / "l" / "checkpoints" / "latest").exists()

        evaluate = [cli, "evaluate", "--run", "runs/s", "--scenes", "students003", "--workers", "1", "--json"]
        (summary,) = json.loads(_run(evaluate, work, env))
        pedestrians = next(s["kept_pedestrians"] for s in scenes if s["scene"] == "students003")
        assert summary["scenes"]["students003"]["replay_irl"]["episodes"] == pedestrians
        exported = json.loads(_run([cli, "export", "--run", "runs/l", "--out", "policy.onnx", "--json"], work, env))
        assert Path(exported["out"]) == Path("policy.onnx") and (work / "policy.onnx").stat().st_size > 1000
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    assert not any(work.glob("data"))  # nothing written beside the runs: the data came from the package
