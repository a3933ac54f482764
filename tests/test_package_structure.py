"""One place per concept, and a documented public API: guards on the package's structure.

Each concept is defined once (angle wrapping in ``slam_gym.angles``, SE(2) compose/between in
``slam_gym.se2``, each choice tuple in one module), and every public name and method says what it
does. Test-only reference implementations live in ``tests/references.py``, not in the package.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import pathlib
import re

import pytest

import slam_gym
from slam_gym.envs import ScoutSLAMEnv

PACKAGE = pathlib.Path(slam_gym.__file__).parent
SOURCES = sorted(PACKAGE.rglob("*.py"))


def _definitions():
    """(module path, kind, name) of every top-level function, class and assignment target."""
    for path in SOURCES:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                yield path.relative_to(PACKAGE).as_posix(), node.name
            elif isinstance(node, ast.Assign) and node in tree.body:
                for target in node.targets:
                    if isinstance(target, ast.Name):
                        yield path.relative_to(PACKAGE).as_posix(), target.id


DEFINITIONS = list(_definitions())


@pytest.mark.parametrize("name,home", [
    ("wrap_angle", "angles.py"),
    ("wrap_half", "angles.py"),
    ("compose", "se2.py"),
    ("between", "se2.py"),
    ("inverse", "se2.py"),
    ("compose_jacobians", "se2.py"),
    ("ASSOCIATIONS", "slam/config.py"),
    ("ESTIMATORS", "slam/config.py"),
    ("SLAM_MODES", "config.py"),
])
def test_a_concept_is_defined_in_one_module(name, home):
    assert [module for module, n in DEFINITIONS if n == name] == [home]


WRAP_FORMULAS = re.compile(r"%\s*\(?\s*2(\.0)?\s*\*\s*(np|math)\.pi|%\s*TWO_PI|np\.(mod|remainder)\(|math\.remainder\(")


def test_no_other_angle_wrapping_formula_hides_in_the_code():
    """The (-pi, pi] wrap is ``slam_gym.angles.wrap_angle``; a hand-written modulo of 2 pi anywhere
    else (package, agents, tests, benchmarks) would bring back a second convention."""
    offenders = []
    for folder in ("slam_gym", "agents", "tests", "benchmarks"):
        for path in sorted((PACKAGE.parent / folder).rglob("*.py")):
            if path.name in ("angles.py", "test_package_structure.py"):
                continue
            for k, line in enumerate(path.read_text().splitlines(), 1):
                if WRAP_FORMULAS.search(line) and "not a heading" not in line:
                    offenders.append(f"{path.relative_to(PACKAGE.parent)}:{k}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_the_estimators_are_the_pose_graph_methods():
    from slam_gym.posegraph import METHODS
    from slam_gym.slam import ESTIMATORS

    assert tuple(METHODS) == ESTIMATORS


def test_wrap_angle_is_on_minus_pi_to_pi_and_keeps_floats_floats():
    from slam_gym.angles import wrap_angle, wrap_half

    assert wrap_angle(3.5) == pytest.approx(3.5 - 2 * 3.141592653589793) and type(wrap_angle(3.5)) is float
    assert wrap_angle(-3.141592653589793) == 3.141592653589793
    assert wrap_half(1.5707963267948966) == -1.5707963267948966
    assert wrap_angle([7.0, -7.0]).tolist() == pytest.approx([7.0 - 6.283185307179586, -7.0 + 6.283185307179586])


def test_reference_implementations_are_not_in_the_package():
    names = {n for _, n in DEFINITIONS}
    assert not names & {"jcbb_reference", "exhaustive_jc", "dense_textbook_update", "unary_d2"}


def test_public_names_are_importable_and_documented():
    for name in slam_gym.__all__:
        value = getattr(slam_gym, name)
        if inspect.isclass(value) or inspect.isfunction(value):
            assert inspect.getdoc(value), name
    assert "public names" in slam_gym.__doc__.lower()


GYMNASIUM_SECTIONS = ("Description", "Action Space", "Observation Space", "Rewards", "Starting State",
                      "Episode End", "Arguments", "Reset Arguments", "Info", "Version History", "References")


def test_the_environment_class_docstring_is_the_manual():
    doc = ScoutSLAMEnv.__doc__
    positions = [doc.find(f"## {section}\n") for section in GYMNASIUM_SECTIONS]
    assert all(p >= 0 for p in positions), [s for s, p in zip(GYMNASIUM_SECTIONS, positions) if p < 0]
    assert positions == sorted(positions)
    from slam_gym.config import KEYWORDS

    missing = [k for k in KEYWORDS if f"``{k}``" not in doc]
    assert not missing, f"keywords not documented on ScoutSLAMEnv: {missing}"


@pytest.mark.parametrize("name", ["teleport", "sample_free_pose", "estimated_map", "world", "camera",
                                  "true_pose", "slam", "render"])
def test_public_methods_of_the_environment_are_documented(name):
    member = inspect.getattr_static(ScoutSLAMEnv, name)
    doc = member.fget.__doc__ if isinstance(member, property) else member.__doc__
    assert doc and len(doc.split()) >= 5, name
    assert f"``{name}" in ScoutSLAMEnv.__doc__ or name == "render"


def test_every_config_dataclass_documents_its_fields():
    """The component configurations are the manual of their settings: each field is named in its
    class docstring."""
    from slam_gym.config import Configs, EnvConfig, SlamConfig
    from slam_gym.place_recognition import PlaceRecognizerConfig
    from slam_gym.robot import RobotConfig
    from slam_gym.sensors import FeatureSensorConfig, RingCameraConfig
    from slam_gym.slam import config as slam_config
    from slam_gym.slam.appearance import AppearanceSLAMConfig
    from slam_gym.world import WorldConfig

    classes = [WorldConfig, RobotConfig, FeatureSensorConfig, RingCameraConfig, SlamConfig, EnvConfig, Configs,
               AppearanceSLAMConfig, PlaceRecognizerConfig]
    classes += [getattr(slam_config, n) for n in ("SensorModel", "GateConfig", "ClutterConfig", "MemoryConfig",
                                                  "KidnapConfig", "RelocationConfig", "SlipConfig", "NoiseAdaptationConfig",
                                                  "FeatureSLAMConfig")]
    for cls in classes:
        doc = cls.__doc__ or ""
        undocumented = [f.name for f in dataclasses.fields(cls) if f.name not in doc]
        assert not undocumented, f"{cls.__name__}: {undocumented}"
