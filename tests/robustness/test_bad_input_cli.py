"""Bad input at every entry point: one error line naming the file, exit 2, nothing written.

Table-driven: each case is a set of input files plus the one that is bad (the "culprit"),
run through ``cclik_drake.cli.main`` for every entry point that reads that kind of file
(``retarget``, ``demo``, ``scenario run``, ``view``). For each: return code 2, stderr
(captured at the file-descriptor level, so Drake's C++ logging counts too) is exactly
one line, contains the culprit's name and no traceback, and neither the output folder
nor the input folder holds any new (partial or temporary) file. ``--debug`` re-raises.
"""

from __future__ import annotations

import builtins
import dataclasses
import os
import pathlib
from pathlib import Path

import pytest

from cclik_drake import cli
from cclik_drake.exceptions import CclikError
from tests.robustness.samples import (
    GOOD_AMC,
    GOOD_ASF,
    GOOD_BVH,
    GOOD_DEEPMIMIC,
    MINIMAL_SDF,
    deepmimic_character,
    deepmimic_motion,
    deepmimic_row,
)

MISSING = object()  # the file is not created
DIRECTORY = object()  # a folder of that name


@dataclasses.dataclass(frozen=True)
class Unreadable:
    """A file with valid ``content`` that cannot be read (permission denied)."""

    content: str


CHARACTER = "humanoid3d_character.txt"


@dataclasses.dataclass(frozen=True)
class Case:
    """Input files, which option each is passed as, and the bad one."""

    id: str
    # File name -> content (str, bytes, MISSING, DIRECTORY or an Unreadable).
    files: dict
    # The bad file; its name must appear in the error line.
    culprit: str
    # Passed as the motion; None: the embedded default motion.
    motion: str | None = None
    model: str | None = None
    joint_map: str | None = None
    character: str | None = None
    scenario: str | None = None
    # Entry points for which the input is not bad (e.g. ``view`` shows any model).
    not_for: tuple[str, ...] = ()


def _bvh(old: str, new: str, count: int = 1) -> str:
    assert old in GOOD_BVH, old
    return GOOD_BVH.replace(old, new, count)


def _motion(case_id: str, content, name: str = "clip.bvh", **extra) -> Case:
    return Case(case_id, {name: content, **extra}, culprit=name, motion=name)


def _deepmimic(case_id: str, content) -> Case:
    return Case(case_id, {"clip.txt": content, CHARACTER: deepmimic_character()},
                culprit="clip.txt", motion="clip.txt")


_ROW = deepmimic_row()
_BINARY = bytes(range(256)) * 8
_CONTROL_JUNK = bytes([1, 2, 3, 4, 5, 6, 7, 8, 14, 15, 16, 200, 250]) * 40  # no NUL
_TRUNCATED_MID_FRAME = GOOD_BVH[:GOOD_BVH.rindex("0 0 10 0") + 4]
_UNBALANCED_OPEN = _bvh("      End Site\n      {\n        OFFSET 0 20 0\n      }\n",
                        "      End Site\n      {\n        OFFSET 0 20 0\n")
_UNBALANCED_CLOSE = _bvh("      }\n    }\n  }\n}\n", "      }\n    }\n  }\n}\n}\n")
_CYCLIC_ASF = GOOD_ASF.replace("    root upper\n    upper lower\n",
                               "    upper lower\n    lower upper\n")

MOTION_CASES = [
    _motion("bvh_missing", MISSING),
    _motion("bvh_empty", ""),
    _motion("bvh_whitespace_only", "  \n\n\t\n"),
    _motion("bvh_directory", DIRECTORY),
    _motion("bvh_unreadable", Unreadable(GOOD_BVH)),
    _motion("bvh_binary_garbage", _BINARY),
    _motion("bvh_control_characters", _CONTROL_JUNK),
    _motion("bvh_not_bvh_text", "hello, this is not a motion\n"),
    _motion("bvh_truncated_in_hierarchy", GOOD_BVH[:GOOD_BVH.index("JOINT Head") + 5]),
    _motion("bvh_truncated_mid_frame", _TRUNCATED_MID_FRAME),
    _motion("bvh_missing_motion", GOOD_BVH[:GOOD_BVH.index("MOTION")]),
    _motion("bvh_row_too_short", _bvh("0 60 0 10 0 0 5 0 0 0 5 0", "0 60 0 10 0 0 5 0 0")),
    _motion("bvh_row_too_long", _bvh("0 60 0 10 0 0 5 0 0 0 5 0", "0 60 0 10 0 0 5 0 0 0 5 0 1")),
    _motion("bvh_channel_count_7", _bvh("CHANNELS 3 Zrotation Xrotation Yrotation",
                                        "CHANNELS 7 Zrotation Xrotation Yrotation")),
    _motion("bvh_channel_count_mismatch", _bvh("CHANNELS 3 Zrotation Xrotation Yrotation",
                                               "CHANNELS 2 Zrotation Xrotation Yrotation")),
    _motion("bvh_unknown_channel", _bvh("CHANNELS 3 Zrotation Xrotation Yrotation",
                                        "CHANNELS 3 Zrotation Xrotation Wrotation")),
    _motion("bvh_frames_count_wrong", _bvh("Frames: 3", "Frames: 5")),
    _motion("bvh_frames_not_a_number", _bvh("Frames: 3", "Frames: three")),
    _motion("bvh_nan_value", _bvh("0 60 0 10 0 0 5", "0 nan 0 10 0 0 5")),
    _motion("bvh_inf_value", _bvh("0 60 0 20 0 0 10", "0 60 0 inf 0 0 10")),
    _motion("bvh_huge_value", _bvh("0 60 0 20 0 0 10", "0 1e308 0 20 0 0 10")),
    _motion("bvh_non_numeric_value", _bvh("0 60 0 10 0 0 5", "0 sixty 0 10 0 0 5")),
    _motion("bvh_nan_offset", _bvh("OFFSET 0 50 0", "OFFSET 0 nan 0")),
    _motion("bvh_unbalanced_open_brace", _UNBALANCED_OPEN),
    _motion("bvh_unbalanced_close_brace", _UNBALANCED_CLOSE),
    _motion("bvh_duplicate_joint_name", _bvh("JOINT Head", "JOINT Spine")),
    _motion("bvh_zero_frame_time", _bvh("Frame Time: 0.0333333", "Frame Time: 0")),
    _motion("bvh_negative_frame_time", _bvh("Frame Time: 0.0333333", "Frame Time: -0.01")),
    _motion("bvh_nan_frame_time", _bvh("Frame Time: 0.0333333", "Frame Time: nan")),
    # 20 file units tall: 20 m (or 20 cm, or 2 cm): fits no unit.
    _motion("bvh_absurd_units_20m", _bvh("OFFSET 0 50 0", "OFFSET 0 0.5 0").replace(
        "OFFSET 0 40 0", "OFFSET 0 19 0").replace("0 60 0 ", "0 0.5 0 ")),
    _motion("bvh_absurd_units_huge", _bvh("OFFSET 0 50 0", "OFFSET 0 50000 0")),
    _motion("unsupported_extension", GOOD_BVH, name="clip.fbx"),
    _motion("no_extension", GOOD_BVH, name="clip"),
    _deepmimic("deepmimic_empty", ""),
    _deepmimic("deepmimic_binary", _BINARY),
    _deepmimic("deepmimic_invalid_json", GOOD_DEEPMIMIC.replace("],", "],,", 1)),
    _deepmimic("deepmimic_truncated", GOOD_DEEPMIMIC[:len(GOOD_DEEPMIMIC) // 2]),
    _deepmimic("deepmimic_no_frames_key", '{"Loop": "wrap"}'),
    _deepmimic("deepmimic_zero_frames", '{"Loop": "wrap", "Frames": []}'),
    _deepmimic("deepmimic_not_an_object", "[1, 2, 3]"),
    _deepmimic("deepmimic_row_too_short", deepmimic_motion([_ROW, _ROW[:-1], _ROW])),
    _deepmimic("deepmimic_row_too_long", deepmimic_motion([_ROW, _ROW + [0.0], _ROW])),
    _deepmimic("deepmimic_row_not_a_list", deepmimic_motion([_ROW, _ROW]).replace(
        "[" + ", ".join(repr(v) for v in _ROW) + "]", "7", 1)),
    _deepmimic("deepmimic_string_value", deepmimic_motion([_ROW, _ROW]).replace(
        "[0.03333333333333333, 0.0", '[0.03333333333333333, "x"', 1)),
    _deepmimic("deepmimic_nan", deepmimic_motion([_ROW, _ROW]).replace(
        "0.03333333333333333, 0.0", "0.03333333333333333, NaN", 1)),
    _deepmimic("deepmimic_infinity", deepmimic_motion([_ROW, _ROW]).replace(
        "0.03333333333333333, 0.0", "0.03333333333333333, Infinity", 1)),
    _deepmimic("deepmimic_zero_duration", deepmimic_motion([deepmimic_row(0.0)] * 3)),
    _deepmimic("deepmimic_negative_duration", deepmimic_motion(
        [deepmimic_row(1 / 30), deepmimic_row(-1 / 30), deepmimic_row(0.0)])),
    _deepmimic("deepmimic_huge_value", deepmimic_motion([_ROW, _ROW]).replace(
        "0.03333333333333333, 0.0", "0.03333333333333333, 1e308", 1)),
    _deepmimic("deepmimic_zero_quaternion", deepmimic_motion([_ROW, _ROW]).replace(
        ", 1.0, 0.0, 0.0, 0.0", ", 0.0, 0.0, 0.0, 0.0", 1)),
    Case("deepmimic_character_missing", {"clip.txt": GOOD_DEEPMIMIC}, culprit=CHARACTER,
         motion="clip.txt"),
    Case("deepmimic_character_garbage", {"clip.txt": GOOD_DEEPMIMIC, CHARACTER: "{]"},
         culprit=CHARACTER, motion="clip.txt"),
    Case("deepmimic_character_duplicate_joint", {
        "clip.txt": GOOD_DEEPMIMIC,
        CHARACTER: deepmimic_character().replace('"left_elbow"', '"right_elbow"')},
        culprit=CHARACTER, motion="clip.txt"),
    Case("deepmimic_character_cycle", {
        "clip.txt": GOOD_DEEPMIMIC,
        CHARACTER: deepmimic_character().replace('"Parent": 1,', '"Parent": 6,', 1)},
        culprit=CHARACTER, motion="clip.txt"),
    Case("asf_cycle", {"clip.amc": GOOD_AMC, "clip.asf": _CYCLIC_ASF}, culprit="clip.asf",
         motion="clip.amc"),
    Case("asf_two_parents", {"clip.amc": GOOD_AMC, "clip.asf": GOOD_ASF.replace(
        "    upper lower\n", "    upper lower\n    root lower\n")}, culprit="clip.asf",
        motion="clip.amc"),
    Case("asf_duplicate_bone", {"clip.amc": GOOD_AMC, "clip.asf": GOOD_ASF.replace(
        "name lower", "name upper")}, culprit="clip.asf", motion="clip.amc"),
    Case("asf_missing", {"clip.amc": GOOD_AMC}, culprit="clip.asf", motion="clip.amc"),
    Case("asf_binary", {"clip.amc": GOOD_AMC, "clip.asf": _BINARY}, culprit="clip.asf",
         motion="clip.amc"),
    Case("amc_truncated_mid_frame", {"clip.amc": GOOD_AMC[:GOOD_AMC.rindex("0 0 20") + 3],
                                     "clip.asf": GOOD_ASF}, culprit="clip.amc",
         motion="clip.amc"),
    Case("amc_nan", {"clip.amc": GOOD_AMC.replace("lower 20", "lower nan"),
                     "clip.asf": GOOD_ASF}, culprit="clip.amc", motion="clip.amc"),
    Case("amc_huge_value", {"clip.amc": GOOD_AMC.replace("root 0 16 0 0 0 0\nupper 0 0 10",
                                                        "root 0 1e308 0 0 0 0\nupper 0 0 10"),
                            "clip.asf": GOOD_ASF}, culprit="clip.amc", motion="clip.amc"),
    Case("amc_wrong_value_count", {"clip.amc": GOOD_AMC.replace("lower 20", "lower 20 3"),
                                   "clip.asf": GOOD_ASF}, culprit="clip.amc",
         motion="clip.amc"),
]

_GOOD_MAP = ("rig: tiny\njoints: {waist: Hips, neck: Head, left_shoulder: Spine, "
             "right_shoulder: Spine, left_elbow: Spine, right_elbow: Spine, "
             "left_wrist: Head, right_wrist: Head}\n")


def _joint_map(case_id: str, content) -> Case:
    return Case(case_id, {"clip.bvh": GOOD_BVH, "map.yaml": content}, culprit="map.yaml",
                motion="clip.bvh", joint_map="map.yaml")


JOINT_MAP_CASES = [
    _joint_map("map_missing", MISSING),
    _joint_map("map_directory", DIRECTORY),
    _joint_map("map_unreadable", Unreadable(_GOOD_MAP)),
    _joint_map("map_empty", ""),
    _joint_map("map_binary", _BINARY),
    _joint_map("map_invalid_yaml", "rig: [unclosed\n"),
    _joint_map("map_not_a_mapping", "- a\n- b\n"),
    _joint_map("map_unknown_key", _GOOD_MAP + "extra: 1\n"),
    _joint_map("map_unknown_descriptor", _GOOD_MAP.replace("neck:", "nek:")),
    _joint_map("map_missing_descriptor", _GOOD_MAP.replace("neck: Head, ", "")),
    _joint_map("map_names_missing_joint", _GOOD_MAP.replace("neck: Head", "neck: Neck")),
    _joint_map("map_joint_not_a_string", _GOOD_MAP.replace("neck: Head", "neck: [1]")),
]


def _character(case_id: str, content) -> Case:
    return Case(case_id, {"clip.txt": GOOD_DEEPMIMIC, "character.json": content},
                culprit="character.json", motion="clip.txt", character="character.json")


CHARACTER_CASES = [
    _character("character_missing", MISSING),
    _character("character_directory", DIRECTORY),
    _character("character_unreadable", Unreadable(deepmimic_character())),
    _character("character_empty", ""),
    _character("character_not_json", "Skeleton: yes\n"),
    _character("character_no_skeleton", '{"BodyDefs": []}'),
    _character("character_nan_attach", deepmimic_character().replace(
        '"AttachY": 0.2', '"AttachY": NaN', 1)),
    _character("character_bad_type", deepmimic_character().replace('"revolute"', '"hinge"', 1)),
]


def _model(case_id: str, content, name: str = "robot.sdf") -> Case:
    return Case(case_id, {name: content}, culprit=name, model=name)


MODEL_CASES = [
    _model("model_missing", MISSING),
    _model("model_directory", DIRECTORY),
    _model("model_empty", ""),
    _model("model_binary", _BINARY),
    _model("model_plain_text", "this is not SDFormat\n"),
    _model("model_truncated_xml", MINIMAL_SDF[:len(MINIMAL_SDF) // 2]),
    # ``view`` shows any model; the others need the 14-DOF humanoid's task frames.
    dataclasses.replace(_model("model_wrong_robot", MINIMAL_SDF), not_for=("view",)),
    _model("model_unknown_extension", MINIMAL_SDF, name="robot.txt"),
]


def _scenario(case_id: str, content) -> Case:
    return Case(case_id, {"scenario.yaml": content}, culprit="scenario.yaml",
                scenario="scenario.yaml")


SCENARIO_CASES = [
    _scenario("scenario_missing", MISSING),
    _scenario("scenario_directory", DIRECTORY),
    _scenario("scenario_unreadable", Unreadable("duration: 0.2\n")),
    _scenario("scenario_empty", ""),
    _scenario("scenario_binary", _BINARY),
    _scenario("scenario_invalid_yaml", "clik: {rate: [\n"),
    _scenario("scenario_unknown_top_key", "motion: default\nbogus: 1\n"),
    _scenario("scenario_unknown_nested_key", "clik:\n  rat: 100\n"),
    _scenario("scenario_wrong_type", "clik:\n  rate: fast\n"),
    _scenario("scenario_wrong_type_list", "duration: [1, 2]\n"),
    _scenario("scenario_bad_method", "clik:\n  method:\n    name: magic\n"),
    _scenario("scenario_negative_rate", "clik:\n  rate: -5\n"),
    _scenario("scenario_not_a_mapping", "- a\n- b\n"),
    _scenario("scenario_section_not_a_mapping", "clik: 5\n"),
    _scenario("scenario_reversed_slice", "reference: {start: 3.0, end: 1.0}\n"),
    _scenario("scenario_bad_obstacle", "obstacles:\n  - {name: wall, shape: blob}\n"),
    _scenario("scenario_obstacle_unknown_key", "obstacles:\n  - {nme: wall}\n"),
    _scenario("scenario_obstacle_bad_size", "obstacles:\n  - {shape: sphere, size: [-1]}\n"),
    _scenario("scenario_unknown_name", "Experiment:\n  duration: 0.2\nOther: {}\n"),
]

# Which entry points read which kind of input.
ENTRY_POINTS = {
    "motion": ("retarget", "demo", "scenario_run"),
    "joint_map": ("retarget", "demo", "scenario_run"),
    "character": ("retarget", "demo", "scenario_run"),
    "model": ("retarget", "demo", "scenario_run", "view"),
    "scenario": ("retarget", "demo", "scenario_run"),
}
TABLE = [(kind, case, entry)
         for kind, cases in (("motion", MOTION_CASES), ("joint_map", JOINT_MAP_CASES),
                             ("character", CHARACTER_CASES), ("model", MODEL_CASES),
                             ("scenario", SCENARIO_CASES))
         for case in cases for entry in ENTRY_POINTS[kind] if entry not in case.not_for]


def _write_inputs(case: Case, folder: Path, monkeypatch) -> None:
    folder.mkdir()
    unreadable = []
    for name, content in case.files.items():
        path = folder / name
        if content is MISSING:
            continue
        if content is DIRECTORY:
            path.mkdir()
        elif isinstance(content, Unreadable):
            path.write_text(content.content)
            path.chmod(0)
            unreadable.append(path)
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
    if unreadable and os.access(unreadable[0], os.R_OK):
        # Running as root: permissions do not stop reads, so make reading fail the way
        # it does for everyone else.
        blocked = {str(p) for p in unreadable}
        real_read_bytes = pathlib.Path.read_bytes
        real_read_text = pathlib.Path.read_text

        def deny(path):
            if str(path) in blocked or str(Path(path).resolve()) in blocked:
                raise PermissionError(13, "Permission denied", str(path))

        def read_bytes(self):
            deny(self)
            return real_read_bytes(self)

        def read_text(self, *args, **kwargs):
            deny(self)
            return real_read_text(self, *args, **kwargs)

        real_open = builtins.open

        def open_(file, *args, **kwargs):
            if isinstance(file, str | os.PathLike):
                deny(file)
            return real_open(file, *args, **kwargs)

        monkeypatch.setattr(pathlib.Path, "read_bytes", read_bytes)
        monkeypatch.setattr(pathlib.Path, "read_text", read_text)
        monkeypatch.setattr(builtins, "open", open_)


def _argv(entry: str, case: Case, inputs: Path, out: Path) -> list[str]:
    def path(name):
        return str(inputs / name)

    motion = path(case.motion) if case.motion else "default"
    if entry == "view":
        return ["view", "--model", path(case.model), "--no-wait"]
    if entry == "scenario_run":
        if case.scenario:
            scenario_file = path(case.scenario)
        else:
            lines = [f"motion: {motion!r}", "duration: 0.2"]
            if case.model:
                lines.append(f"model: {path(case.model)!r}")
            if case.joint_map:
                lines.append(f"joint_map: {path(case.joint_map)!r}")
            if case.character:
                lines.append(f"character: {path(case.character)!r}")
            scenario_file = str(out.parent / "run_scenario.yaml")
            Path(scenario_file).write_text("\n".join(lines) + "\n")
        return ["scenario", "run", scenario_file, "--out", str(out / "RUN.npz"),
                "--no-progress"]
    options = []
    for option in ("model", "joint_map", "character", "scenario"):
        value = getattr(case, option)
        if value:
            options += [f"--{option.replace('_', '-')}", path(value)]
    if entry == "retarget":
        return ["retarget", motion, "--out", str(out / "RUN.npz"), "--no-progress",
                "--duration", "0.2", *options]
    assert entry == "demo"
    return ["demo", "--motion", motion, "--out", str(out / "demo"), "--no-meshcat",
            "--no-progress", "--duration", "0.2", *options]


def _snapshot(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize(("kind", "case", "entry"), TABLE,
                         ids=[f"{entry}-{case.id}" for _, case, entry in TABLE])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(kind, case, entry, tmp_path,
                                                         monkeypatch, capfd):
    inputs, out = tmp_path / "in", tmp_path / "out"
    _write_inputs(case, inputs, monkeypatch)
    out.mkdir()
    before = _snapshot(inputs)
    argv = _argv(entry, case, inputs, out)
    capfd.readouterr()
    code = cli.main(argv)
    captured = capfd.readouterr()
    err = captured.err.strip()
    assert code == 2, f"exit {code}; stderr: {err}"
    assert "Traceback" not in err and "Traceback" not in captured.out
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got:\n{err}"
    command = "scenario" if entry == "scenario_run" else entry
    assert lines[0].startswith(f"cclik-drake {command}: error: "), lines[0]
    assert case.culprit in lines[0], f"{case.culprit!r} not named in: {lines[0]}"
    assert list(out.iterdir()) == [], "output written despite the error"
    assert _snapshot(inputs) == before, "temporary or partial file left in the input folder"


@pytest.mark.parametrize("entry", ["retarget", "demo", "scenario_run", "view"])
def test_debug_shows_the_traceback(entry, tmp_path, monkeypatch):
    case = _model("model_plain_text", "this is not SDFormat\n")
    inputs, out = tmp_path / "in", tmp_path / "out"
    _write_inputs(case, inputs, monkeypatch)
    out.mkdir()
    with pytest.raises(CclikError, match="robot.sdf"):
        cli.main(["--debug", *_argv(entry, case, inputs, out)])


_API_CASES = {case.id: case for _, case, _ in TABLE}.values()


@pytest.mark.parametrize("case", _API_CASES, ids=[case.id for case in _API_CASES])
def test_python_api_raises_one_line_cclik_error(case, tmp_path, monkeypatch):
    """The same inputs through the library: a CclikError naming the file, nothing else."""
    from cclik_drake.model import load_robot_model
    from cclik_drake.motion.joint_map import load_joint_map
    from cclik_drake.motion.reading import read_motion
    from cclik_drake.runner import run_scenario
    from cclik_drake.scenario import Scenario, load_scenario

    inputs = tmp_path / "in"
    _write_inputs(case, inputs, monkeypatch)

    def path(name):
        return str(inputs / name) if name else ""

    calls = []
    if case.scenario:
        calls.append(lambda: load_scenario(path(case.scenario)))
    else:
        scenario = Scenario(motion=path(case.motion) or "default", model=path(case.model),
                            joint_map=path(case.joint_map), character=path(case.character),
                            duration=0.2)
        calls.append(lambda: run_scenario(scenario))
    if case.motion and not case.joint_map:
        calls.append(lambda: read_motion(path(case.motion),
                                         character=path(case.character) or None))
    if case.joint_map and case.id != "map_names_missing_joint":  # a valid map file
        calls.append(lambda: load_joint_map(path(case.joint_map)))
    if case.model:
        calls.append(lambda: load_robot_model(model_path=path(case.model)))
    for call in calls:
        with pytest.raises(CclikError) as info:
            call()
        message = str(info.value)
        assert case.culprit in message and len(message.splitlines()) == 1, message


# -- report and bench (skipped while their subcommands do not exist) -------------------

def _has_subcommand(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(f"cclik_drake.cli.{name}") is not None


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> bytes:
    """The bytes of a valid short RUN.npz."""
    out = tmp_path_factory.mktemp("good_run") / "RUN.npz"
    assert cli.main(["retarget", "default", "--out", str(out), "--duration", "0.2",
                     "--no-progress"]) == 0
    return out.read_bytes()


def _bad_runs(good: bytes, folder: Path) -> None:
    import io
    import zipfile

    import numpy as np

    (folder / "directory.npz").mkdir()
    (folder / "empty.npz").write_bytes(b"")
    (folder / "binary.npz").write_bytes(_BINARY)
    (folder / "text.npz").write_text("hello\n")
    (folder / "truncated.npz").write_bytes(good[:len(good) // 2])
    with zipfile.ZipFile(folder / "no_keys.npz", "w") as archive:
        archive.writestr("a.npy", b"x")
    arrays = dict(np.load(io.BytesIO(good)))
    arrays["q"] = arrays["q"].copy()
    arrays["q"][2, 3] = np.nan
    np.savez(folder / "nan_q.npz", **arrays)
    npy = io.BytesIO()
    np.save(npy, np.zeros(3))
    (folder / "plain_npy.npz").write_bytes(npy.getvalue())


_BAD_RUNS = ("missing.npz", "directory.npz", "empty.npz", "binary.npz", "text.npz",
             "truncated.npz", "no_keys.npz", "nan_q.npz", "plain_npy.npz")


@pytest.mark.skipif(not _has_subcommand("report"), reason="report subcommand not present")
@pytest.mark.parametrize("name", _BAD_RUNS)
def test_report_bad_run_file(name, good_run, tmp_path, capfd):
    inputs = tmp_path / "in"
    inputs.mkdir()
    _bad_runs(good_run, inputs)
    before = _snapshot(inputs)
    capfd.readouterr()
    code = cli.main(["report", str(inputs / name)])
    err = capfd.readouterr().err.strip()
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("cclik-drake report: error: ") and name in lines[0]
    assert _snapshot(inputs) == before  # no report folder, no partial file


@pytest.mark.skipif(not _has_subcommand("bench"), reason="bench subcommand not present")
@pytest.mark.parametrize("motions", ["missing_folder", "a_file.bvh", "empty_folder"])
def test_bench_bad_motions_folder(motions, tmp_path, capfd):
    (tmp_path / "a_file.bvh").write_text(GOOD_BVH)
    (tmp_path / "empty_folder").mkdir()
    out = tmp_path / "bench_out"
    capfd.readouterr()
    code = cli.main(["bench", "--motions", str(tmp_path / motions), "--out", str(out),
                     "--no-progress", "--duration", "0.2"])
    err = capfd.readouterr().err.strip()
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert motions in lines[0]
    assert not out.exists()
