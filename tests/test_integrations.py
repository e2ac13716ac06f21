"""Each pipeline integration run for real: the Python API on files, on an open ``Usd.Stage`` and on a loaded
``pygltflib.GLTF2``; the Pyblish plugins under ``pyblish.util.publish``; the example publish hook; and the
pre-commit hook installed by pre-commit itself from this checkout into a temporary asset repository.

pre-commit and pyblish-base are optional here: their tests skip where the package is missing, and fail
instead when ``KFUSD_REQUIRE_INTEGRATIONS=1``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process
from builders.pipeline import FRAMES, GLTF_KEYS, USD_KEYS, dense_gltf, dense_usd

import kfusd
from kfusd.check import check_file
from kfusd.io import open_document

ROOT = Path(__file__).resolve().parents[1]


def need(module: str, package: str) -> None:
    """Skip (or fail under KFUSD_REQUIRE_INTEGRATIONS=1) when ``module`` is not importable."""
    if importlib.util.find_spec(module) is None:
        msg = f"{package} is not installed (pip install {package})"
        if os.environ.get("KFUSD_REQUIRE_INTEGRATIONS") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def keys(path: Path) -> int:
    return sum(c.keys for c in open_document(path).animations.clips)


@pytest.fixture(scope="module")
def assets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("assets")
    dense_usd(d / "walk.usda")
    dense_gltf(d / "wave.glb")
    dense_gltf(d / "wave.gltf")
    return d


@pytest.fixture
def work(assets: Path, tmp_path: Path) -> Path:
    """A fresh copy of the dense assets."""
    for f in assets.iterdir():
        shutil.copy2(f, tmp_path / f.name)
    return tmp_path


# ------------------------------------------------------------------------------------------------ API


def test_api_compress_file_returns_the_report(work: Path) -> None:
    src = work / "walk.usda"
    before = digest(src)
    report = kfusd.compress_asset(src, max_error="1mm")
    assert report.output == work / "walk.kf.usda" and report.output.is_file()
    assert (work / "walk.kf.report.json").is_file()
    assert report.keys_before == USD_KEYS and 0 < report.keys_after < USD_KEYS == keys(src)
    assert keys(report.output) == report.keys_after
    assert 0 <= report.max_error_m <= 0.001
    assert digest(src) == before
    dry = kfusd.compress_asset(src, work / "never.usda", dry_run=True, max_error="1mm")
    assert dry.keys_after == report.keys_after and not (work / "never.usda").exists()
    with pytest.raises(kfusd.UsageError, match="not a length"):
        kfusd.compress_asset(src, max_error="a bit")
    with pytest.raises(kfusd.InputError, match="no such file"):
        kfusd.compress_asset(work / "absent.usda")


def test_api_compress_stage_on_an_open_stage_with_unsaved_edits(work: Path) -> None:
    from pxr import Usd, UsdSkel

    src = work / "walk.usda"
    before = digest(src)
    stage = Usd.Stage.Open(str(src))
    stage.GetPrimAtPath("/Char").SetCustomDataByKey("publishVersion", 7)  # unsaved: must reach the output
    rotations = UsdSkel.Animation(stage.GetPrimAtPath("/Char/Skel/Anim")).GetRotationsAttr()
    out = work / "publish" / "walk.usdc"
    out.parent.mkdir()
    report = kfusd.compress_stage(stage, out, max_error="1mm")
    assert isinstance(report, kfusd.Report) and report.output == out
    assert (work / "publish" / "walk.report.json").is_file()
    assert report.keys_after < report.keys_before == USD_KEYS
    # the open stage and the file on disk are as they were
    assert len(rotations.GetTimeSamples()) == FRAMES
    assert digest(src) == before
    thinned = Usd.Stage.Open(str(out))
    assert thinned.GetPrimAtPath("/Char").GetCustomDataByKey("publishVersion") == 7
    anim = UsdSkel.Animation(thinned.GetPrimAtPath("/Char/Skel/Anim"))
    assert 2 <= len(anim.GetRotationsAttr().GetTimeSamples()) < FRAMES
    assert check_file(out, against=src).passed


def test_api_compress_stage_on_an_in_memory_stage(work: Path) -> None:
    from pxr import Sdf, Usd

    stage = Usd.Stage.CreateInMemory("shot.usda")
    stage.GetRootLayer().TransferContent(Sdf.Layer.FindOrOpen(str(work / "walk.usda")))
    out = work / "memory.usda"
    report = kfusd.compress_stage(stage, out, report=False)
    assert out.is_file() and not (work / "memory.report.json").exists()
    assert keys(out) == report.keys_after < USD_KEYS


def test_api_compress_gltf_on_a_loaded_pygltflib_document(work: Path) -> None:
    import pygltflib

    for name in ("wave.glb", "wave.gltf"):
        src = work / name
        before = digest(src)
        gltf = pygltflib.GLTF2().load(str(src))
        snapshot = gltf.to_json()
        out = work / f"web_{name}"
        report = kfusd.compress_gltf(gltf, out)
        assert out.is_file() and keys(out) == report.keys_after < report.keys_before == GLTF_KEYS
        assert gltf.to_json() == snapshot and digest(src) == before
        assert check_file(out, against=src).passed


def test_api_check_asset(work: Path) -> None:
    from kfusd.api import check_asset

    dense = check_asset(work / "wave.glb")
    assert not dense.passed and "could still shed" in dense.reason
    assert check_asset(work / "wave.glb", max_savings=1.0).passed
    thinned = kfusd.compress_asset(work / "wave.glb").output
    assert check_asset(thinned).passed
    assert check_asset(thinned, against=work / "wave.glb").passed
    with pytest.raises(kfusd.UsageError):
        check_asset(thinned, max_savings=5)


# ------------------------------------------------------------------------------------------------ Pyblish


@pytest.fixture
def pyblish_api():
    need("pyblish", "pyblish-base")
    import pyblish.api

    from kfusd.integrations import pyblish_plugin

    pyblish.api.deregister_all_plugins()
    pyblish.api.deregister_all_paths()
    pyblish_plugin.register()
    yield pyblish.api
    pyblish.api.deregister_all_plugins()
    pyblish.api.deregister_all_paths()


def publish(pyblish_api, **instances: dict) -> object:
    """Run pyblish.util.publish on a context holding one "animation" instance per keyword."""
    import pyblish.util

    context = pyblish_api.Context()
    for name, data in instances.items():
        instance = context.create_instance(name, family="animation")
        instance.data.update(data)
    pyblish.util.publish(context)
    return context


def errors(context) -> list[str]:
    return [str(r["error"]) for r in context.data["results"] if r["error"] is not None]


def test_pyblish_extracts_a_thinned_file_on_publish(pyblish_api, work: Path) -> None:
    src = work / "walk.usda"
    before = digest(src)
    staging = work / "staging"
    context = publish(pyblish_api, walk={"path": str(src), "stagingDir": str(staging)})
    assert errors(context) == []
    ran = {r["plugin"].__name__ for r in context.data["results"]}
    assert ran == {"ValidateKfusdPolicy", "ExtractKfusdThinned"}
    (instance,) = list(context)
    out = Path(instance.data["kfusdOutput"])
    assert out == staging / "walk.kf.usda" and out.is_file() and (staging / "walk.kf.report.json").is_file()
    assert keys(out) == instance.data["kfusdReport"]["keys_after"] < USD_KEYS
    assert instance.data["representations"] == [
        {"name": "usda", "ext": "usda", "files": "walk.kf.usda", "stagingDir": str(staging)}
    ]
    assert digest(src) == before
    assert check_file(out).passed


def test_pyblish_validation_fails_an_unthinned_asset_and_nothing_is_extracted(pyblish_api, work: Path) -> None:
    context = publish(pyblish_api, wave={"path": str(work / "wave.glb"), "kfusdThin": False})
    (failure,) = errors(context)
    assert "wave.glb" in failure and "could still shed" in failure
    (instance,) = list(context)
    assert "kfusdOutput" not in instance.data and not instance.data["kfusdCheck"]["passed"]

    # one failing instance stops the extraction of every instance (Pyblish's validation gate)
    context = publish(
        pyblish_api,
        wave={"path": str(work / "wave.glb"), "kfusdThin": False},
        walk={"path": str(work / "walk.usda"), "stagingDir": str(work / "staging")},
    )
    assert len(errors(context)) == 1 and not (work / "staging" / "walk.kf.usda").exists()

    # an unreadable file fails validation with its one-line message
    (work / "broken.usda").write_text("#usda 1.0\n(\n nonsense\n")
    context = publish(pyblish_api, broken={"path": str(work / "broken.usda")})
    (failure,) = errors(context)
    assert "broken.usda" in failure and "\n" not in failure


def test_pyblish_validation_passes_a_thinned_asset_against_its_source(pyblish_api, work: Path) -> None:
    thinned = kfusd.compress_asset(work / "wave.glb").output
    context = publish(
        pyblish_api, wave={"path": str(thinned), "kfusdThin": False, "kfusdSource": str(work / "wave.glb")}
    )
    assert errors(context) == []
    (instance,) = list(context)
    assert instance.data["kfusdCheck"]["passed"] and instance.data["kfusdCheck"]["max_error_m"] <= 0.001
    # over a tighter budget, the same file fails
    context = publish(
        pyblish_api,
        wave={
            "path": str(thinned),
            "kfusdThin": False,
            "kfusdSource": str(work / "wave.glb"),
            "kfusdOptions": {"max_error": "1e-7m"},
        },
    )
    (failure,) = errors(context)
    assert "over the" in failure and "budget" in failure


def test_pyblish_settings_come_from_config_then_context_then_instance(pyblish_api, work: Path) -> None:
    (work / "kfusd.toml").write_text('max_error = "2cm"\n')
    context = publish(pyblish_api, walk={"path": str(work / "walk.usda"), "stagingDir": str(work / "a")})
    assert errors(context) == []
    assert next(iter(context)).data["kfusdReport"]["options"]["max_error_m"] == pytest.approx(0.02)

    import pyblish.util

    context = pyblish_api.Context()
    context.data["kfusdOptions"] = {"max_error": "5mm"}
    inst = context.create_instance("walk", family="animation")
    inst.data.update(path=str(work / "walk.usda"), stagingDir=str(work / "b"))
    pyblish.util.publish(context)
    assert errors(context) == []
    assert inst.data["kfusdReport"]["options"]["max_error_m"] == pytest.approx(0.005)
    inst.data.update(kfusdOptions={"max_error": "0.5mm"}, stagingDir=str(work / "c"))
    del context.data["results"]
    pyblish.util.publish(context)
    assert inst.data["kfusdReport"]["options"]["max_error_m"] == pytest.approx(0.0005)


def test_pyblish_discovers_the_plugins_from_their_folder(pyblish_api) -> None:
    from kfusd.integrations import pyblish_plugin

    pyblish_api.deregister_all_plugins()
    pyblish_api.register_plugin_path(pyblish_plugin.PLUGIN_DIR)
    names = {p.__name__ for p in pyblish_api.discover()}
    assert {"ValidateKfusdPolicy", "ExtractKfusdThinned"} <= names


# ------------------------------------------------------------------------------------------------ publish hook


def test_publish_hook_thins_on_publish_like_toolkit_would_drive_it(work: Path, caplog) -> None:
    from kfusd.integrations.publish_hook import KfusdPublishPlugin, PublishItem

    hook = KfusdPublishPlugin()
    settings = {"kfusd max error": "1mm", "kfusd keep": None, "kfusd thin": True}
    item = PublishItem("walk", {"path": str(work / "walk.usda"), "publish_path": str(work / "pub" / "walk_v003.usda")})
    (work / "pub").mkdir()
    assert hook.accept(settings, item)["accepted"]
    assert not hook.accept(settings, PublishItem("clip", {"path": "clip.bvh"}))["accepted"]
    assert not hook.accept(settings, PublishItem("notes", {"path": "notes.txt"}))["accepted"]
    assert hook.validate(settings, item)
    hook.publish(settings, item)
    out = Path(item.properties["publish_path"])
    assert (
        out == work / "pub" / "walk_v003.usda" and keys(out) == item.properties["kfusd_report"]["keys_after"] < USD_KEYS
    )
    with caplog.at_level(logging.INFO, logger="kfusd.publish"):
        hook.finalize(settings, item)
    assert "saved" in caplog.text


def test_publish_hook_publish_as_is_checks_the_policy(work: Path, caplog) -> None:
    from kfusd.integrations.publish_hook import KfusdPublishPlugin, PublishItem, thin_for_publish

    hook = KfusdPublishPlugin()
    as_is = {"kfusd thin": False}
    with caplog.at_level(logging.ERROR, logger="kfusd.publish"):
        assert not hook.validate(as_is, PublishItem("wave", {"path": str(work / "wave.glb")}))
    assert "could still shed" in caplog.text
    report = thin_for_publish(work / "wave.glb", work / "wave_pub.glb", max_error="1mm")
    assert hook.validate(as_is, PublishItem("wave", {"path": str(report.output)}))
    assert hook.validate(
        {"kfusd thin": False, "kfusd max savings": 1.0}, PublishItem("w", {"path": str(work / "wave.glb")})
    )
    (work / "broken.glb").write_bytes(b"nope")
    assert not hook.validate({}, PublishItem("broken", {"path": str(work / "broken.glb")}))


# ------------------------------------------------------------------------------------------------ pre-commit


GIT_ENV = {
    "GIT_AUTHOR_NAME": "kfusd test",
    "GIT_AUTHOR_EMAIL": "test@example.invalid",
    "GIT_COMMITTER_NAME": "kfusd test",
    "GIT_COMMITTER_EMAIL": "test@example.invalid",
    "GIT_CONFIG_GLOBAL": os.devnull,
    "GIT_CONFIG_NOSYSTEM": "1",
}


def git(*args: str, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def pre_commit_repo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """An asset repository whose .pre-commit-config.yaml uses kfusd-check from a snapshot of this checkout (its
    working tree, committed into a scratch repository), with the hook's environment installed once."""
    need("pre_commit", "pre-commit")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(GIT_ENV, PRE_COMMIT_HOME=str(tmp_path_factory.mktemp("pre-commit-home")), PIP_NO_INPUT="1")
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    # The hook's environment sees this interpreter's site-packages (where it is a system one, as on a developer
    # machine; a venv's own packages stay invisible): pip then installs only kfusd itself from the checkout,
    # instead of downloading usd-core, numpy and scipy again. Where they are not there, pip fetches them.
    env["VIRTUALENV_SYSTEM_SITE_PACKAGES"] = "1"

    hooks = tmp_path_factory.mktemp("hook-repo")
    for name in ("pyproject.toml", "README.md", ".pre-commit-hooks.yaml"):
        shutil.copy2(ROOT / name, hooks / name)
    shutil.copytree(ROOT / "kfusd", hooks / "kfusd", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for args in (["init", "-q"], ["add", "."], ["commit", "-q", "-m", "snapshot"]):
        assert git(*args, cwd=hooks, env=env).returncode == 0
    rev = git("rev-parse", "HEAD", cwd=hooks, env=env).stdout.strip()

    repo = tmp_path_factory.mktemp("asset-repo")
    assert git("init", "-q", cwd=repo, env=env).returncode == 0
    (repo / ".pre-commit-config.yaml").write_text(
        f"repos:\n  - repo: {hooks}\n    rev: {rev}\n    hooks:\n      - id: kfusd-check\n"
    )
    pre_commit = [sys.executable, "-m", "pre_commit"]
    for args in (["install"], ["install-hooks"]):
        proc = subprocess.run([*pre_commit, *args], cwd=repo, env=env, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    return repo, env


def test_pre_commit_hook_blocks_an_unthinned_asset_and_lets_the_thinned_one_in(
    pre_commit_repo: tuple[Path, dict[str, str]], assets: Path
) -> None:
    repo, env = pre_commit_repo
    shutil.copy2(assets / "walk.usda", repo / "walk.usda")
    assert git("add", ".pre-commit-config.yaml", "walk.usda", cwd=repo, env=env).returncode == 0
    blocked = git("commit", "-m", "dense walk", cwd=repo, env=env)
    assert blocked.returncode != 0
    output = blocked.stdout + blocked.stderr
    assert "kfusd check" in output and "Failed" in output
    assert "walk.usda: FAIL: could still shed" in output
    assert git("rev-parse", "--verify", "-q", "HEAD", cwd=repo, env=env).returncode != 0  # nothing committed

    # thin it in place with this checkout's kfusd (in this process), as the failure message says, and commit again
    thin = kfusd_in_process("compress", "walk.usda", "--in-place", "-q", cwd=repo)
    assert thin.returncode == 0, thin.stderr
    assert git("add", "walk.usda", cwd=repo, env=env).returncode == 0
    done = git("commit", "-m", "thinned walk", cwd=repo, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "kfusd check" in done.stdout + done.stderr and "Passed" in done.stdout + done.stderr
    assert git("ls-files", cwd=repo, env=env).stdout.split() == [".pre-commit-config.yaml", "walk.usda"]


def test_pre_commit_run_on_files_reports_each_failure(
    pre_commit_repo: tuple[Path, dict[str, str]], assets: Path
) -> None:
    repo, env = pre_commit_repo
    shutil.copy2(assets / "wave.glb", repo / "wave.glb")
    (repo / "notes.txt").write_text("not animation\n")
    proc = subprocess.run(
        [sys.executable, "-m", "pre_commit", "run", "kfusd-check", "--files", "wave.glb", "notes.txt"],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "wave.glb: FAIL: could still shed" in proc.stdout and "notes.txt" not in proc.stdout
