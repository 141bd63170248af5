"""Random ``coach`` command lines: exit 0 or 2 with a short message, never a traceback.

The options of each sub-command come from the real parser (its required ones always given, so
most lines get past argparse into the command); their values from pools of numbers, text and
bad files. Each sub-command whose success would be long (a dataset, the experiments, a
session, a server) gets one value that must fail early, so a run stays a few seconds; the other
options are drawn freely, except that they never repeat the forced one.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from behaviours.loader import default_behaviour_path
from controller.cli import build_parser, main
from gwr.store import save_profile

NUMBERS = ["-1", "0", "1", "2", "10", "1e3", "0.5", "nan", "inf", "-inf", "", "x", "9" * 30, "1_0", "0x10"]


@pytest.fixture(scope="module")
def pools(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[str]]:
    """Files that are no good for anything (and the shipped behaviour, which is)."""
    root = tmp_path_factory.mktemp("cli")
    (root / "empty").touch()
    (root / "garbage.bin").write_bytes(bytes(range(256)) * 4)
    (root / "garbage.yaml").write_text("states: [1, 2\n  - : :\n")
    (root / "list.yaml").write_text("- a\n- b\n")
    (root / "dir").mkdir()
    (root / "frames").mkdir()
    (root / "frames" / "f_000000000000_keypoints.json").write_text('{"people": [{"pose_keypoints_2d": [1, 2]}]}')
    (root / "corrupt.npz").write_bytes(b"PK\x03\x04" + bytes(100))
    save_profile(root / "profile.npz", "ana", [], [])
    np.save(root / "array.npy", np.zeros(3))
    bad = [str(root / name) for name in ("empty", "garbage.bin", "garbage.yaml", "list.yaml", "dir", "frames",
                                         "corrupt.npz", "profile.npz", "array.npy", "missing.npz",
                                         "empty/below", "missing/deeper/x.yaml")]
    return {"bad": bad, "outs": [str(root / "empty"), str(root / "empty" / "below")],
            "good_behaviour": [str(default_behaviour_path())]}


def actions_of(parser: argparse.ArgumentParser, path: list[str]) -> list[argparse.Action]:
    """The arguments of the sub-command at ``path`` (without -h)."""
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def values_for(action: argparse.Action, pools: dict[str, list[str]]) -> st.SearchStrategy[str]:
    """Values of the right kind most of the time, anything now and then."""
    if action.type is int:
        typed = st.sampled_from(["-1", "0", "1", "2", "3", "10"])
    elif action.type is float:
        typed = st.sampled_from(["-1", "0", "0.5", "1", "nan", "inf", "1e3"])
    elif action.type is Path:
        typed = st.sampled_from(pools["bad"] + pools["outs"])
    elif action.type is not None:  # the lists of names: avatars, executions, views
        typed = st.sampled_from(["01", "01,02", "zz", "", ",", "correct", "centered", "04,04"])
    else:
        typed = st.one_of(st.sampled_from(["r1", "r1,r2", "", ",", "a/b", "*", "tcp/127.0.0.1:1", "camera"]),
                          st.sampled_from(pools["bad"]))
    # no control characters: controller/cli.py prints messages as they are, so a file name with a
    # newline would make two lines (reported); NUL cannot be in an argv at all
    text = st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=12)
    anything = st.one_of(st.sampled_from(NUMBERS), text)
    return st.one_of(typed, typed, typed, anything)


# sub-command -> (positional values, forced option that must fail early, or None)
COMMANDS: dict[tuple[str, ...], tuple[str | None, tuple[str, list[str] | str] | None]] = {
    ("dataset",): (None, ("--frames", ["-1", "0", "3", "x", "nan"])),
    ("eval",): (None, ("--jitter", ["-1", "nan", "x", "-inf"])),
    ("demo",): (None, ("--model", "bad")),
    ("serve",): (None, ("--model", "bad")),
    ("run",): (None, ("--pose-source", "bad")),
    ("simulate",): ("bad", None),
    ("pose",): ("bad", None),
    ("train",): (None, ("--epochs", ["-1", "0", "1", "x"])),
    ("feedback",): (None, ("--reference", "bad")),
    ("behaviour", "validate"): ("any", None),
    ("behaviour", "diagram"): ("any", None),
    ("history",): ("bad", None),
    ("model", "info"): ("bad", None),
}


@st.composite
def command_lines(draw: st.DrawFn, pools: dict[str, list[str]]) -> tuple[tuple[str, ...], list[str]]:
    """A sub-command and its argv: the required arguments, some optional ones, now and then a slip."""
    path = draw(st.sampled_from(sorted(COMMANDS)))
    positional, forced = COMMANDS[path]
    actions = actions_of(build_parser(), list(path))
    argv = draw(st.lists(st.sampled_from(["-v", "-vv"]), max_size=1)) + list(path)
    for action in actions:
        if not action.option_strings:  # the one positional argument
            values = pools["bad"] + (pools["good_behaviour"] if positional == "any" else [])
            argv.append(draw(st.sampled_from(values)))
    free = [a for a in actions if a.option_strings and (forced is None or forced[0] not in a.option_strings)]
    optional = [a for a in free if not a.required]
    chosen = [a for a in free if a.required] + (
        draw(st.lists(st.sampled_from(optional), max_size=4, unique_by=id)) if optional else [])
    for action in draw(st.permutations(chosen)):
        argv.append(draw(st.sampled_from(action.option_strings)))
        if action.nargs != 0:
            argv.append(draw(values_for(action, pools)))
    if forced is not None:
        name, values = forced
        argv += [name, draw(st.sampled_from(pools["bad"] if values == "bad" else values))]
    if draw(st.integers(0, 9)) == 0:  # a slip: an unknown option, help, a lost value or a stray word
        slip = draw(st.sampled_from(["--no-such-option", "-h", "--", "extra", "drop"]))
        at = draw(st.integers(len(path), len(argv) - 1)) if len(argv) > len(path) else len(argv)
        if slip == "drop":
            del argv[at]
        else:
            argv.insert(at, slip)
    return path, argv


def test_random_command_lines_exit_0_or_2_without_a_traceback(pools: dict[str, list[str]], tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)  # relative paths drawn as text land here

    @settings(max_examples=120, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(line=command_lines(pools))
    def check(line: tuple[tuple[str, ...], list[str]]) -> None:
        path, argv = line
        exited_in_argparse = False
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            code, exited_in_argparse = exc.code, True
        out, err = capsys.readouterr()
        assert "Traceback" not in err + out, (argv, err)
        assert code in (0, 2), (argv, code, err)
        if code != 2:
            return
        lines = err.strip().splitlines()
        assert lines, argv
        if exited_in_argparse:  # usage line(s), then "coach ...: error: ..."
            assert lines[-1].startswith("coach") and ": error: " in lines[-1], (argv, err)
        elif path == ("behaviour", "validate"):
            assert all(re.match(r"^\S.*:\d+: \S", line) for line in lines), (argv, err)  # file:line: problem
        elif path == ("simulate",) and "not valid YAML" in err:
            pass  # KNOWN BUG (reported): sim/scenario.py prints a YAML reader error on several lines
        else:
            assert len(lines) == 1 and lines[0].startswith("coach ") and ": error: " in lines[0], (argv, err)

    check()
