"""Property: every bad input to `pbrl` (keys, values, files, run folders, checkpoints, exported
policies) ends in exit code 2 and exactly one line on stderr that quotes what was wrong (the
misspelled key, the bad value, the file), never a traceback, and writes nothing. The cases come
from a seeded generator over the typed config schema: every key gets bad values (>= 100 cases)."""

import dataclasses
import json
import random
import re
import subprocess
import sys
import typing
from pathlib import Path
from typing import Literal, get_args, get_origin

import pytest
import yaml

from pbrl_torchrl.cli import main
from pbrl_torchrl.recipes.config import RunConfig
from pbrl_torchrl.recipes.yaml_loader import UNION_ORIGINS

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
    str: ["nope", "[x]"],  # a name no registry knows, not a string
    "literal": ["nope", "3", "[ppo]"],
    "list": ["5", "[a]", "[0]", "[-3]", "{a: 1}"],
    "dict": ["5", "[1, 2]", "text"],
}
EXIT_BAD_INPUT = 2  # cli.main: a PbrlError (ConfigError, CheckpointError, ...) or a usage error; 1 is the system refusing (a full disk)


def said(*parts, end=False):
    """A pattern for a message that contains ``parts`` in this order (and ends with the last one)."""
    return ".*".join(re.escape(p) for p in parts) + ("$" if end else "")


def value_said(key, value):
    """The message of a bad value: it starts with the key and ends with the value as it was read
    (``yes`` is True, ``.nan`` is nan, ``abc`` is 'abc')."""
    return said(f"error: {key} ", f"got {yaml.safe_load(value)!r}", end=True)


# keys whose bad values read differently: (value, pattern), the pattern naming the value
BAD_STRINGS = {
    "name": [
        (v, said(f"error: name {v!r} must be one path component"))
        for v in ["../escape", "/abs/path", "a/b", "", "..", "-lead"]
    ],
    "env.name": [
        ("nosuchtask", said("error: env.name: unknown env 'nosuchtask'")),
        ("gym:NoSuchEnv-v9", said("error: env.name: unknown gymnasium env id 'NoSuchEnv-v9'")),
        ("dmc:nosuch-task", said("error: env.name: unknown dm_control task 'nosuch-task'")),
    ],
    "env.device": [(v, value_said("env.device", v)) for v in ["banana", "cuda:x", "gpu", "CPU"]],
    "train.run_dir": [
        ("", said("error: train.run_dir must be a folder path, got an empty string", end=True)),
        ("[a]", value_said("train.run_dir", "[a]")),
    ],
    "plugins": [
        ("[no_such_plugin_module]", said("error: plugins: importing 'no_such_plugin_module' failed")),
        ("5", value_said("plugins", "5")),
        ("[0]", value_said("plugins", "[0]")),
    ],
    # a list of mappings: an element that is not one is named by its index
    "replay.schedule": [
        ("5", value_said("replay.schedule", "5")),
        ("[a]", said("error: replay.schedule[0] must be a mapping, got 'a'", end=True)),
        (
            "[{from_env_steps: 5, hyperparameters: {}}]",
            said("error: replay.schedule must be a list of", "segment 0 from_env_steps"),
        ),
    ],
    # not a key to set: the message names the key and says what to write instead (no value to show)
    "plugin_sections": [
        (v, said("error: plugin_sections is filled from the registered algorithms' sections", end=False))
        for v in ["5", "text"]
    ],
}


def bad_values(key, tp):
    """(value, pattern the one-line message must match) for a leaf field of the config."""
    origin = get_origin(tp)
    if origin in UNION_ORIGINS and type(None) in get_args(tp):  # int | None: env.seed
        (tp,) = [a for a in get_args(tp) if a is not type(None)]
        origin = get_origin(tp)
    if key in BAD_STRINGS:
        return BAD_STRINGS[key]
    if origin is Literal:
        values = BAD_BY_TYPE["literal"]
    elif origin is list:  # a bad element may be named by its index instead: "ppo.hidden[0] must be an integer, got 'a'"
        return [
            (
                v,
                value_said(key, v)
                if v != "[a]"
                else f"(?:{value_said(key, v)})|(?:{said(f'error: {key}[0] ', repr('a'), end=True)})",
            )
            for v in BAD_BY_TYPE["list"]
        ]
    elif origin is dict or tp is dict:
        values = BAD_BY_TYPE["dict"]
    else:
        values = BAD_BY_TYPE.get(tp, [])
    return [(v, value_said(key, v)) for v in values]


def typo(rng, key):
    section, _, leaf = key.rpartition(".")
    i = rng.randrange(len(leaf))
    op = rng.choice(["drop", "double", "swap", "upper"])
    if op == "drop" and len(leaf) > 2:
        leaf = leaf[:i] + leaf[i + 1 :]
    elif op == "swap" and len(leaf) > 2 and i < len(leaf) - 1 and leaf[i] != leaf[i + 1]:
        leaf = leaf[:i] + leaf[i + 1] + leaf[i] + leaf[i + 2 :]
    elif op == "upper" and leaf[i].isalpha():
        leaf = leaf[:i] + leaf[i].upper() + leaf[i + 1 :]
    else:
        leaf = leaf[:i] + leaf[i] + leaf[i:]
    return f"{section}.{leaf}" if section else leaf


def generate_cases(sandbox: Path):
    """(label, argv, pattern the one-line message must match) for every case; files are written
    into sandbox/inputs. The patterns quote what was wrong: the misspelled key (not the key it
    suggests), the bad value as read, the file or folder."""
    rng = random.Random(SEED)
    runs = sandbox / "runs"
    base = ["train", PENDULUM, f"train.run_dir={runs}"]
    fields = schema_fields()
    cases = []
    valid = {k for k, _ in fields}
    for key, _ in rng.sample(fields, 40):  # misspelled keys
        bad = typo(rng, key)
        if bad not in valid:
            cases.append((f"typo {bad}", base + [f"{bad}=1"], said(f"unknown config key '{bad}'")))
    for key, tp in fields:  # two bad values for every field (the override comes after base's train.run_dir)
        values = bad_values(key, tp)
        for value, pattern in rng.sample(values, min(2, len(values))):
            cases.append((f"{key}={value}", base + [f"{key}={value}"], pattern))
    inputs = sandbox / "inputs"
    inputs.mkdir()
    files = {
        "malformed.yaml": (b"ppo: [1, 2\nenv: {name: x", "is not valid YAML"),
        "python_tag.yaml": (b"name: !!python/object/apply:os.system ['echo pwned']\n", "python/object/apply:os.system"),
        "binary.yaml": (bytes(range(256)) * 4, "is not UTF-8 text"),
        "empty.yaml": (b"", "is empty"),
        "list.yaml": (b"- 1\n- 2\n", "must hold a mapping at top level, got list"),
        "scalar.yaml": (b"42\n", "must hold a mapping at top level, got int"),
        "tabs.yaml": (b"ppo:\n\thidden: [1]\n", "found character '\\t'"),
    }
    for name, (data, why) in files.items():
        (inputs / name).write_bytes(data)
        cases.append(
            (
                f"file {name}",
                ["train", str(inputs / name), f"train.run_dir={runs}"],
                said(f"config file '{inputs / name}' ", why),
            )
        )
    (inputs / "section_not_mapping.yaml").write_bytes(b"ppo: 5\n")
    cases.append(
        (
            "file section_not_mapping.yaml",
            ["train", str(inputs / "section_not_mapping.yaml"), f"train.run_dir={runs}"],
            said("error: ppo must be a mapping of PPOSettings fields, got 5", end=True),
        )
    )
    cases.append(
        (
            "config is a directory",
            ["train", str(inputs), f"train.run_dir={runs}"],
            said(f"config file '{inputs}' is a directory"),
        )
    )
    cases.append(
        (
            "config does not exist",
            ["train", str(inputs / "nope.yaml")],
            said(f"config file '{inputs / 'nope.yaml'}' does not exist"),
        )
    )
    (inputs / "a_file").write_text("x")
    cases.append(
        (
            "run_dir is a file",
            ["train", PENDULUM, f"train.run_dir={inputs / 'a_file'}"],
            said(f"train.run_dir '{inputs / 'a_file'}' is a file"),
        )
    )
    cases.append(
        (
            "run_dir under a file",
            ["train", PENDULUM, f"train.run_dir={inputs / 'a_file' / 'sub'}"],
            said(f"train.run_dir '{inputs / 'a_file' / 'sub'}' cannot be created: '{inputs / 'a_file'}' is a file"),
        )
    )
    cases.append(
        (
            "run_dir in /proc",
            ["train", PENDULUM, "train.run_dir=/proc/nope"],
            said("train.run_dir '/proc/nope' is not writable"),
        )
    )
    cases.append(
        (
            "override without =",
            ["train", PENDULUM, f"train.run_dir={runs}", "ppo.epochs"],
            said("override 'ppo.epochs' must look like"),
        )
    )
    cases.append(
        (
            "override bad yaml",
            ["train", PENDULUM, f"train.run_dir={runs}", "ppo.hidden=[1,"],
            said("override 'ppo.hidden=[1,': the value is not valid YAML"),
        )
    )
    cases.append(
        (
            "override empty key part",
            ["train", PENDULUM, f"train.run_dir={runs}", "ppo..epochs=3"],
            said("override key 'ppo..epochs'"),
        )
    )
    cases.append(("seed too large", base + [f"seed={2**40}"], value_said("seed", str(2**40))))
    for key, value in (("algorithm", "PPO"), ("population.mutation", "PERTURB"), ("train.logger", "CSV")):
        # a registered name in another case: refused (`PPO` ran the defaults, not the recipe's ppo: section)
        cases.append((f"{key}={value}", base + [f"{key}={value}"], said(f"error: {key} ", f"got {value!r} (names")))
    cases.append(
        (
            "hp default outside range",
            base + ["population.hyperparameters={kl_threshold: {low: 0.1, high: 0.2, default: 0.5}}"],
            said("population.hyperparameters.kl_threshold: default (0.5) must lie in [low, high] = [0.1, 0.2]"),
        )
    )
    cases.append(
        (
            "hp unknown",
            base + ["population.hyperparameters={lr: {low: 1, high: 2, default: 1}}"],
            said("population.hyperparameters: unknown key(s) ['lr']"),
        )
    )
    cases.append(
        (
            "env kwargs unknown",
            base + ["env.kwargs={no_such_option: 1}"],
            said("env.kwargs {'no_such_option': 1}", "'no_such_option'"),
        )
    )
    cases.append(("memory", base + ["population.size=10000000"], said("error: population.size=10000000 ", "GiB")))
    # resume and checkpoints
    fake = sandbox / "fake_run"
    (fake / "checkpoints").mkdir(parents=True)
    (fake / "config.yaml").write_text(Path(PENDULUM).read_text())
    cases.append(
        (
            "resume nonexistent",
            ["train", "--resume", str(sandbox / "no_run")],
            said(f"error: {sandbox / 'no_run'} is not a run directory"),
        )
    )
    cases.append(
        (
            "resume a file",
            ["train", "--resume", str(inputs / "a_file")],
            said(f"error: {inputs / 'a_file'} is not a run directory"),
        )
    )
    for label, manifest in [
        ("[]", "[]"),
        ("no entries", json.dumps({"format": "pbrl_torchrl.checkpoints.v1"})),
        ("bad entries", json.dumps({"format": "pbrl_torchrl.checkpoints.v1", "entries": [1]})),
        ("not json", "{oops"),
        ("other format", json.dumps({"format": "x", "entries": []})),
    ]:
        d = sandbox / f"manifest_{len(cases)}"
        shutil_copytree(fake, d)
        (d / "checkpoints" / "manifest.json").write_text(manifest)
        cases.append(
            (f"manifest {label}", ["train", "--resume", str(d)], said(f"{d / 'checkpoints' / 'manifest.json'}"))
        )
    cases.append(
        (
            "resume bad override",
            ["train", "--resume", str(fake), "population.size=8"],
            said("cannot change 'population.size' when resuming"),
        )
    )
    # deployment tools
    cases.append(
        (
            "export nonexistent run",
            ["export", str(sandbox / "no_run"), "--out", str(sandbox / "x.pt2")],
            said(f"pbrl export: error: '{sandbox / 'no_run'}' is not a run directory"),
        )
    )
    cases.append(
        (
            "export not a run",
            ["export", str(inputs), "--out", str(sandbox / "x.pt2")],
            said(f"pbrl export: error: '{inputs}' is not a run directory"),
        )
    )
    cases.append(
        (
            "evaluate nonexistent",
            ["evaluate", str(sandbox / "nonexist.pt2")],
            said(f"'{sandbox / 'nonexist.pt2'}' does not exist"),
        )
    )
    cases.append(
        (
            "evaluate not a pt2",
            ["evaluate", str(inputs / "binary.yaml")],
            said(f"'{inputs / 'binary.yaml'}' is not an exported policy"),
        )
    )
    cases.append(("evaluate a directory", ["evaluate", str(inputs)], said(f"'{inputs}' is not a file")))
    cases.append(
        (
            "plot nonexistent",
            ["plot", str(sandbox / "no_run")],
            said(f"pbrl plot: no such run directory: {sandbox / 'no_run'}", end=True),
        )
    )
    return cases


def shutil_copytree(src, dst):
    import shutil

    shutil.copytree(src, dst)


def tree(path: Path) -> dict:
    return {str(p.relative_to(path)): (p.stat().st_size if p.is_file() else -1) for p in path.rglob("*")}


def test_every_config_key_gets_bad_values():
    """The generator leaves no key out (a key with no bad value would never be checked)."""
    assert [key for key, tp in schema_fields() if not bad_values(key, tp)] == []
    assert {"algorithm", "population.mutation", "train.logger", "env.seed", "train.run_dir"} <= {
        k for k, _ in schema_fields()
    }


def test_at_least_100_bad_inputs_each_end_in_one_clear_line(tmp_path, capsys, monkeypatch):
    sandbox = tmp_path / "sandbox"
    sandbox.mkdir()
    cases = generate_cases(sandbox)
    assert len(cases) >= 100, len(cases)
    assert f": {len(cases)} cases)" in (ROOT / "docs/reliability.md").read_text(), (
        "docs/reliability.md gives another case count"
    )
    monkeypatch.chdir(sandbox)
    before = tree(sandbox)
    failures = []
    for label, argv, pattern in cases:
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse usage errors exit 2 with a usage line
            code = exit_.code
        captured = capsys.readouterr()
        lines = (captured.out + captured.err).strip().splitlines()
        problems = []
        if code != EXIT_BAD_INPUT:
            problems.append(f"exit {code}, not {EXIT_BAD_INPUT}")
        if len(lines) != 1 or captured.out.strip():
            problems.append(
                f"{len(lines)} lines of output ({len(captured.out.strip().splitlines())} on stdout), not one on stderr"
            )
        if "Traceback" in captured.err or "internal error" in captured.err:
            problems.append("traceback or internal error")
        if not re.search(pattern, captured.err.strip()):
            problems.append(f"message does not match {pattern!r}")
        after = tree(sandbox)
        # a resume takes the run folder's lock file (inside the run folder, which it may write)
        written = sorted(
            k for k in set(after) - set(before) if not (argv[:2] == ["train", "--resume"] and k.endswith("/.lock"))
        )
        if written or any(after[k] != before[k] for k in before if k in after and not k.endswith("/.lock")):
            problems.append(f"wrote {written}")
        before = after
        if problems:
            failures.append(f"{label}: {', '.join(problems)}\n    {(captured.out + captured.err).strip()[:300]}")
    assert not failures, f"{len(failures)} of {len(cases)} cases:\n" + "\n".join(failures)


@pytest.mark.parametrize(
    "argv,pattern",
    [
        (["train", "configs/"], said("config file 'configs' is a directory")),
        (["train", "configs/ppo/pendulum.yaml", "env.device=banana"], value_said("env.device", "banana")),
        (["train", "configs/ppo/pendulum.yaml", "ppo.critic_coeff=.nan"], value_said("ppo.critic_coeff", ".nan")),
        (
            ["train", "configs/ppo/pendulum.yaml", "env.name=dmc:nosuch-task"],
            said("unknown dm_control task 'nosuch-task'"),
        ),
        (["evaluate", "nonexist.pt2"], said("'nonexist.pt2' does not exist")),
    ],
    ids=["config-dir", "device", "nan", "dmc-name", "evaluate"],
)
def test_the_installed_entry_point_prints_no_traceback(argv, pattern, tmp_path):
    """The `pbrl` console script pip installed (next to this interpreter), run as a user runs it:
    one line on stderr, nothing on stdout, exit 2."""
    pbrl = Path(sys.executable).parent / "pbrl"
    assert pbrl.is_file(), f"{pbrl} is missing: install the package (pip install -e .) to test its entry point"
    result = subprocess.run(
        [str(pbrl), *argv, f"train.run_dir={tmp_path}"] if argv[0] == "train" else [str(pbrl), *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == EXIT_BAD_INPUT and result.stdout == "", (
        result.returncode,
        result.stdout,
        result.stderr[-2000:],
    )
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.stderr and re.search(pattern, result.stderr.strip()), result.stderr
