"""What runs code (docs/security.md): plugins are announced and, when nobody chose them, refused
before anything is imported."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pbrl_torchrl.checkpoint import CheckpointManager
from pbrl_torchrl.cli import main
from pbrl_torchrl.recipes.config import ConfigError, load_config
from pbrl_torchrl.recipes.plugins import PluginRefused, record_path, remember, remembered

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = ROOT / "configs/ppo/pendulum.yaml"
SMALL = ["env.envs_per_member=4", "ppo.horizon=32", "ppo.minibatch_size=64", "ppo.hidden=[16,16]", "train.progress=false",
         "population.n_start=64", "population.n_evo=64", "train.checkpoint_every=1", "ppo.epochs=1", "population.size=2",
         "env.kwargs={max_episode_steps: 50}"]


def plugin(folder: Path, name: str, marker: Path) -> Path:
    """A plugin file that leaves ``marker`` when it runs (each test names its own: one module per stem)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.py"
    path.write_text(f"from pathlib import Path\nPath({str(marker)!r}).write_text('ran')\n")
    return path


def recipe(folder: Path, plugins: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "recipe.yaml"
    path.write_text(PENDULUM.read_text() + f"plugins: {json.dumps(plugins)}\n")
    return path


def _empty(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# -- the rule --------------------------------------------------------------------------------------
def test_a_plugin_outside_every_chosen_folder_is_refused_before_it_runs(tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    marker = tmp_path / "ran_outside"
    evil = plugin(tmp_path / "elsewhere", "sec_outside", marker)
    path = recipe(tmp_path / "proj", [str(evil)])
    with pytest.raises(PluginRefused) as err:
        load_config(path)
    text = str(err.value)
    assert str(evil) in text and "--trust-plugins" in text and "PBRL_TRUST_PLUGINS=1" in text
    assert main(["config", str(path)]) == 2
    line = one_line_error(capsys)
    assert line.startswith("pbrl config: error: plugins: refusing to import") and str(evil) in line
    assert not marker.exists()


@pytest.mark.parametrize("how", ["dotdot", "symlink"])
def test_dotdot_and_symlinks_are_resolved_before_the_folders_are_compared(tmp_path, monkeypatch, how):
    monkeypatch.chdir(_empty(tmp_path / "work"))
    marker = tmp_path / f"ran_{how}"
    evil = plugin(tmp_path / "elsewhere", f"sec_{how}", marker)
    proj = tmp_path / "proj"
    proj.mkdir()
    if how == "dotdot":
        named = f"../elsewhere/{evil.name}"  # relative to the recipe, pointing out of its folder
    else:
        (proj / "inside.py").symlink_to(evil)  # looks inside the recipe's folder, is not
        named = "inside.py"
    with pytest.raises(PluginRefused, match="refusing to import"):
        load_config(recipe(proj, [named]))
    assert not marker.exists()


def test_a_plugin_beside_its_recipe_is_imported_and_announced(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(_empty(tmp_path / "work"))
    marker = tmp_path / "ran_beside"
    mine = plugin(tmp_path / "proj", "sec_beside", marker)
    cfg = load_config(recipe(tmp_path / "proj", [mine.name]))
    assert marker.read_text() == "ran" and cfg.plugins == [str(mine.resolve())]
    err = capsys.readouterr().err
    assert f"pbrl: importing plugin {mine.resolve()} (in {mine.parent.resolve()}, the folder of its config)" in err
    load_config(recipe(tmp_path / "proj", [mine.name]))  # once per process: nothing runs or is said again
    assert "importing plugin" not in capsys.readouterr().err


def test_the_current_directory_counts_but_not_when_it_is_the_home_folder(tmp_path, monkeypatch):
    home = _empty(tmp_path / "home")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(home)
    deep = plugin(home / "Downloads" / "run", "sec_deep", tmp_path / "ran_deep")
    with pytest.raises(PluginRefused):  # the home folder holds everything: only its own files count
        load_config(None, [f"plugins=[{deep}]"])
    top = plugin(home, "sec_top", tmp_path / "ran_top")
    assert load_config(None, [f"plugins=[{top}]"]).plugins == [str(top.resolve())]
    project = _empty(home / "project")
    monkeypatch.chdir(project)
    inner = plugin(project / "ext", "sec_inner", tmp_path / "ran_inner")
    assert load_config(None, [f"plugins=[{inner}]"]).plugins == [str(inner.resolve())]


def test_trust_comes_only_from_the_flag_or_the_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(_empty(tmp_path / "work"))
    marker = tmp_path / "ran_trusted"
    evil = plugin(tmp_path / "elsewhere", "sec_trusted", marker)
    monkeypatch.setenv("PBRL_TRUST_PLUGINS", "0")
    with pytest.raises(PluginRefused):
        load_config(None, [f"plugins=[{evil}]"])
    assert not marker.exists()
    monkeypatch.delenv("PBRL_TRUST_PLUGINS")
    assert main(["config", f"plugins=[{evil}]", "--trust-plugins", "--changed"]) == 0
    assert marker.exists() and "trusted by --trust-plugins" in capsys.readouterr().err
    assert "PBRL_TRUST_PLUGINS" not in os.environ  # the flag lasts for its command only


def test_module_names_are_checked_and_announced(tmp_path, monkeypatch, capsys):
    with pytest.raises(ConfigError, match="neither a .py file nor a module name"):
        load_config(None, ["plugins=['os; rm -rf x']"])
    (tmp_path / "sec_module.py").write_text("VALUE = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # as an installed module would be
    assert load_config(None, ["plugins=[sec_module]"]).plugins == ["sec_module"]
    assert "pbrl: importing plugin module sec_module" in capsys.readouterr().err


def test_the_record_holds_only_files_this_process_imported(tmp_path, monkeypatch):
    monkeypatch.chdir(_empty(tmp_path / "work"))
    mine = plugin(tmp_path / "proj", "sec_record", tmp_path / "ran_record")
    cfg = load_config(recipe(tmp_path / "proj", [mine.name]))
    never = str(tmp_path / "elsewhere" / "never_imported.py")
    assert remember([*cfg.plugins, never])
    assert remembered() == {str(mine.resolve())}
    assert (record_path().stat().st_mode & 0o777) == 0o600 and (record_path().parent.stat().st_mode & 0o777) == 0o700


# -- run folders: resume, plot, export, readback ---------------------------------------------------
def _train_small(tmp_path, *args) -> Path:
    assert main(["train", *args, *SMALL, "train.total_env_steps=128", f"train.run_dir={tmp_path / 'runs'}", "name=r"]) == 0
    return tmp_path / "runs" / "r"


def test_a_received_run_folder_naming_an_outside_plugin(tmp_path, monkeypatch, capsys):
    """Resume refuses it (nothing imported), plot, readback and export never import it, and
    ``--trust-plugins`` resumes it."""
    import yaml

    from pbrl_torchrl.logging import read_member_scalars

    run = _train_small(tmp_path, str(PENDULUM))
    marker = tmp_path / "ran_received"
    evil = plugin(tmp_path / "elsewhere", "sec_received", marker)
    config = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**config, "plugins": [str(evil)]}, sort_keys=False))
    manager = CheckpointManager(run / "checkpoints")  # the checkpoint's own config too (export reads that one)
    entry, state = manager.load_latest()
    state["config"]["plugins"] = [str(evil)]
    manager.save(state, iteration=entry["iteration"], env_steps=entry["env_steps"])
    monkeypatch.chdir(_empty(tmp_path / "work"))
    capsys.readouterr()

    assert main(["train", "--resume", str(run), "train.total_env_steps=192"]) == 2
    line = one_line_error(capsys)
    assert "refusing to import" in line and str(evil) in line and "--trust-plugins" in line
    assert main(["plot", str(run), "--metric", "lr"]) == 0
    assert len(read_member_scalars(run)) > 0
    assert main(["export", str(run), "--member", "0", "--out", str(tmp_path / "m.pt2")]) == 2
    assert "refusing to import" in one_line_error(capsys)
    assert not marker.exists()

    assert main(["train", "--resume", str(run), "--trust-plugins", "train.total_env_steps=192"]) == 0
    assert marker.exists() and f"importing plugin {evil}" in capsys.readouterr().err


def test_a_run_made_from_a_recipe_with_a_plugin_beside_it_resumes_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(_empty(tmp_path / "work"))
    mine = plugin(tmp_path / "proj", "sec_own_run", tmp_path / "ran_own")
    run = _train_small(tmp_path, str(recipe(tmp_path / "proj", [mine.name])))
    assert str(mine.resolve()) in remembered()
    elsewhere = _empty(tmp_path / "elsewhere")
    cmd = [sys.executable, "-m", "pbrl_torchrl.cli", "train", "--resume", str(run), "train.total_env_steps=192"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"importing plugin {mine.resolve()} (a run you started imported it" in done.stderr
    # the record is what allowed it: without it the same resume is refused, before torch is imported
    fresh = {**env, "XDG_STATE_HOME": str(_empty(tmp_path / "fresh_state"))}
    refused = subprocess.run(cmd, cwd=elsewhere, env=fresh, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "refusing to import" in refused.stderr and str(mine.resolve()) in refused.stderr


def test_a_campaign_of_your_protocol_trusts_its_plugins_and_refuses_a_swapped_config(tmp_path, monkeypatch):
    from pbrl_torchrl.experiments.campaign import plan_campaign

    monkeypatch.chdir(_empty(tmp_path / "work"))
    mine = plugin(tmp_path / "proj", "sec_campaign", tmp_path / "ran_campaign")
    recipe(tmp_path / "proj", [mine.name])
    protocol = tmp_path / "proj" / "protocol.yaml"
    protocol.write_text("base: recipe.yaml\nvariants:\n  - {name: p2, runs: 1, overrides: [population.size=2]}\n")
    out = tmp_path / "campaign"
    runs = plan_campaign(protocol, out)
    stored = out / "configs" / f"{runs[0].name}.yaml"
    # a worker is a fresh process in another directory: the record lets it import the plugin
    code = f"from pbrl_torchrl.recipes.config import load_config; print(load_config({str(stored)!r}).plugins)"
    worker = subprocess.run([sys.executable, "-c", code], cwd=_empty(tmp_path / "elsewhere"), capture_output=True, text=True, timeout=120)
    assert worker.returncode == 0 and str(mine.resolve()) in worker.stdout, worker.stderr[-2000:]
    marker = tmp_path / "ran_swapped"
    evil = plugin(tmp_path / "outside", "sec_swapped", marker)
    stored.write_text(stored.read_text().replace(str(mine.resolve()), str(evil)))
    with pytest.raises(ConfigError, match="refusing to import") as err:
        plan_campaign(protocol, out)  # a resumed campaign's saved configs are checked before any worker starts
    assert str(stored) in str(err.value) and not marker.exists()
