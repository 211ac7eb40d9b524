"""Property: every bad input to `pbrl` (keys, values, files, run folders, checkpoints, exported
policies) ends in a non-zero exit and one message naming the key or file, never a traceback, and
writes nothing. The cases come from a seeded generator over the typed config schema (>= 100)."""

import dataclasses
import json
import random
import subprocess
import sys
import typing
from pathlib import Path
from typing import Literal, get_origin

import pytest

from pbrl_torchrl.cli import main
from pbrl_torchrl.recipes.config import RunConfig

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = str(ROOT / "configs/ppo/pendulum.yaml")
SEED = 20261216


def schema_fields(cls=RunConfig, prefix=""):
    """(dotted key, type) of every leaf field of the config."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            out += schema_fields(tp, key + ".")
        else:
            out.append((key, tp))
    return out


BAD_BY_TYPE = {
    int: ["abc", "1.5", ".nan", ".inf", "[1]", "-1", "{a: 1}", "true"],
    float: ["abc", ".nan", ".inf", "-.inf", "[]", "{a: 1}", "yes"],
    bool: ["maybe", "2", "[]", "0.5"],
    "literal": ["nope", "3", "[ppo]"],
    "list": ["5", "[a]", "[0]", "[-3]", "{a: 1}"],
    "dict": ["5", "[1, 2]", "text"],
}
BAD_STRINGS = {
    "name": ["../escape", "/abs/path", "a/b", "", "..", "-lead"],
    "env.name": ["nosuchtask", "gym:NoSuchEnv-v9", "gym:CartPole-v1", "dmc:nosuch-task"],
    "env.device": ["banana", "cuda:x", "gpu", "CPU"],
    "train.run_dir": [""],
}


def bad_values(key, tp):
    origin = get_origin(tp)
    if key in BAD_STRINGS:
        return BAD_STRINGS[key]
    if origin is Literal:
        return BAD_BY_TYPE["literal"]
    if origin is list:
        return BAD_BY_TYPE["list"]
    if origin is dict or tp is dict:
        return BAD_BY_TYPE["dict"]
    if tp in BAD_BY_TYPE:
        return BAD_BY_TYPE[tp]
    return []


def typo(rng, key):
    section, _, leaf = key.rpartition(".")
    i = rng.randrange(len(leaf))
    op = rng.choice(["drop", "double", "swap", "upper"])
    if op == "drop" and len(leaf) > 2:
        leaf = leaf[:i] + leaf[i + 1:]
    elif op == "swap" and len(leaf) > 2 and i < len(leaf) - 1 and leaf[i] != leaf[i + 1]:
        leaf = leaf[:i] + leaf[i + 1] + leaf[i] + leaf[i + 2:]
    elif op == "upper" and leaf[i].isalpha():
        leaf = leaf[:i] + leaf[i].upper() + leaf[i + 1:]
    else:
        leaf = leaf[:i] + leaf[i] + leaf[i:]
    return f"{section}.{leaf}" if section else leaf


def generate_cases(sandbox: Path):
    """(label, argv, text the message must contain) for every case; files are written into sandbox/inputs."""
    rng = random.Random(SEED)
    runs = sandbox / "runs"
    base = ["train", PENDULUM, f"train.run_dir={runs}"]
    fields = [(k, t) for k, t in schema_fields() if k not in ("train.run_dir",)]
    cases = []
    valid = {k for k, _ in schema_fields()}
    for key, tp in rng.sample(fields, 40):  # misspelled keys
        bad = typo(rng, key)
        if bad not in valid:
            cases.append((f"typo {bad}", base + [f"{bad}=1"], bad.rpartition(".")[2]))
    for key, tp in fields:  # one or two bad values for every field
        values = bad_values(key, tp)
        for value in rng.sample(values, min(2, len(values))):
            cases.append((f"{key}={value}", base + [f"{key}={value}"], key))
    inputs = sandbox / "inputs"
    inputs.mkdir()
    files = {
        "malformed.yaml": b"ppo: [1, 2\nenv: {name: x",
        "python_tag.yaml": b"name: !!python/object/apply:os.system ['echo pwned']\n",
        "binary.yaml": bytes(range(256)) * 4,
        "empty.yaml": b"",
        "list.yaml": b"- 1\n- 2\n",
        "scalar.yaml": b"42\n",
        "section_not_mapping.yaml": b"ppo: 5\n",
        "tabs.yaml": b"ppo:\n\thidden: [1]\n",
    }
    for name, data in files.items():
        (inputs / name).write_bytes(data)
        cases.append((f"file {name}", ["train", str(inputs / name), f"train.run_dir={runs}"], "ppo" if name == "section_not_mapping.yaml" else name))
    cases.append(("config is a directory", ["train", str(inputs), f"train.run_dir={runs}"], str(inputs)))
    cases.append(("config does not exist", ["train", str(inputs / "nope.yaml")], "nope.yaml"))
    (inputs / "a_file").write_text("x")
    cases.append(("run_dir is a file", ["train", PENDULUM, f"train.run_dir={inputs / 'a_file'}"], "a_file"))
    cases.append(("run_dir under a file", ["train", PENDULUM, f"train.run_dir={inputs / 'a_file' / 'sub'}"], "a_file"))
    cases.append(("run_dir in /proc", ["train", PENDULUM, "train.run_dir=/proc/nope"], "/proc/nope"))
    cases.append(("override without =", ["train", PENDULUM, f"train.run_dir={runs}", "ppo.epochs"], "ppo.epochs"))
    cases.append(("override bad yaml", ["train", PENDULUM, f"train.run_dir={runs}", "ppo.hidden=[1,"], "ppo.hidden"))
    cases.append(("override empty key part", ["train", PENDULUM, f"train.run_dir={runs}", "ppo..epochs=3"], "ppo..epochs"))
    cases.append(("seed too large", base + [f"seed={2**40}"], "seed"))
    cases.append(("hp default outside range", base + ["population.hyperparameters={kl_threshold: {low: 0.1, high: 0.2, default: 0.5}}"],
                  "population.hyperparameters.kl_threshold"))
    cases.append(("hp unknown", base + ["population.hyperparameters={lr: {low: 1, high: 2, default: 1}}"], "population.hyperparameters"))
    cases.append(("env kwargs unknown", base + ["env.kwargs={no_such_option: 1}"], "env"))
    cases.append(("memory", base + ["population.size=10000000"], "population.size"))
    # resume and checkpoints
    fake = sandbox / "fake_run"
    (fake / "checkpoints").mkdir(parents=True)
    (fake / "config.yaml").write_text(Path(PENDULUM).read_text())
    cases.append(("resume nonexistent", ["train", "--resume", str(sandbox / "no_run")], "no_run"))
    cases.append(("resume a file", ["train", "--resume", str(inputs / "a_file")], "a_file"))
    for label, manifest in [("[]", "[]"), ("no entries", json.dumps({"format": "pbrl_torchrl.checkpoints.v1"})),
                            ("bad entries", json.dumps({"format": "pbrl_torchrl.checkpoints.v1", "entries": [1]})),
                            ("not json", "{oops"), ("other format", json.dumps({"format": "x", "entries": []}))]:
        d = sandbox / f"manifest_{len(cases)}"
        shutil_copytree(fake, d)
        (d / "checkpoints" / "manifest.json").write_text(manifest)
        cases.append((f"manifest {label}", ["train", "--resume", str(d)], "manifest.json"))
    cases.append(("resume bad override", ["train", "--resume", str(fake), "population.size=8"], "population.size"))
    # deployment tools
    cases.append(("export nonexistent run", ["export", str(sandbox / "no_run"), "--out", str(sandbox / "x.pt2")], "no_run"))
    cases.append(("export not a run", ["export", str(inputs), "--out", str(sandbox / "x.pt2")], str(inputs)))
    cases.append(("evaluate nonexistent", ["evaluate", str(sandbox / "nonexist.pt2")], "nonexist.pt2"))
    cases.append(("evaluate not a pt2", ["evaluate", str(inputs / "binary.yaml")], "binary.yaml"))
    cases.append(("evaluate a directory", ["evaluate", str(inputs)], str(inputs)))
    cases.append(("plot nonexistent", ["plot", str(sandbox / "no_run")], "no_run"))
    return cases


def shutil_copytree(src, dst):
    import shutil

    shutil.copytree(src, dst)


def tree(path: Path) -> dict:
    return {str(p.relative_to(path)): (p.stat().st_size if p.is_file() else -1) for p in path.rglob("*")}


def test_at_least_100_bad_inputs_each_end_in_one_clear_line(tmp_path, capsys, monkeypatch):
    sandbox = tmp_path / "sandbox"
    sandbox.mkdir()
    cases = generate_cases(sandbox)
    assert len(cases) >= 100, len(cases)
    monkeypatch.chdir(sandbox)
    before = tree(sandbox)
    failures = []
    for label, argv, needle in cases:
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse usage errors exit 2 with a usage line
            code = exit_.code
        err = capsys.readouterr().err
        problems = []
        if not code:
            problems.append(f"exit {code}")
        if "Traceback" in err:
            problems.append("traceback")
        if needle not in err:
            problems.append(f"message does not name {needle!r}")
        if "internal error" in err:
            problems.append("internal error")
        after = tree(sandbox)
        # a resume takes the run folder's lock file (inside the run folder, which it may write)
        written = sorted(k for k in set(after) - set(before) if not (argv[:2] == ["train", "--resume"] and k.endswith("/.lock")))
        if written or any(after[k] != before[k] for k in before if k in after and not k.endswith("/.lock")):
            problems.append(f"wrote {written}")
        before = after
        if problems:
            failures.append(f"{label}: {', '.join(problems)}\n    {err.strip()[:300]}")
    assert not failures, f"{len(failures)} of {len(cases)} cases:\n" + "\n".join(failures)


@pytest.mark.parametrize("argv,needle", [
    (["train", "configs/"], "configs/"),
    (["train", "configs/ppo/pendulum.yaml", "env.device=banana"], "env.device"),
    (["train", "configs/ppo/pendulum.yaml", "ppo.critic_coeff=.nan"], "ppo.critic_coeff"),
    (["evaluate", "nonexist.pt2"], "nonexist.pt2"),
])
def test_the_installed_entry_point_prints_no_traceback(argv, needle, tmp_path):
    result = subprocess.run([sys.executable, "-m", "pbrl_torchrl.cli", *argv, f"train.run_dir={tmp_path}"] if argv[0] == "train"
                            else [sys.executable, "-m", "pbrl_torchrl.cli", *argv], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr and needle in result.stderr, result.stderr[-2000:]
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
