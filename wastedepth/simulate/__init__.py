"""Seeded outdoor-scene simulator: RGB, RealSense-like depth, VLP-16-like scans, exact ground truth.

``Simulator(scene, rig)`` ray-casts a static scene (textured ground, background clutter and 1-12
waste items of the four classes) once; ``sim.frame(i)`` adds fresh seeded sensor noise.
Ground-truth depth of an object is the median camera-frame Z of its visible pixels in the
noise-free render (see :mod:`wastedepth.simulate.simulator`). Recordings on disk are described
in ``docs/recording.md``.
"""

from wastedepth.simulate.randomize import random_scene
from wastedepth.simulate.recording import (
    read_recording,
    write_random_sequence,
    write_recording,
    write_sequence,
)
from wastedepth.simulate.scene import (
    CLASSES,
    SCENARIO_NAMES,
    CameraPose,
    Clutter,
    Lighting,
    ScenarioError,
    Scene,
    SceneObject,
    load_scenario,
    scene_from_dict,
    scene_to_dict,
)
from wastedepth.simulate.simulator import ObjectTruth, SimFrame, SimRig, Simulator

__all__ = [
    "CLASSES",
    "SCENARIO_NAMES",
    "CameraPose",
    "Clutter",
    "Lighting",
    "ObjectTruth",
    "ScenarioError",
    "Scene",
    "SceneObject",
    "SimFrame",
    "SimRig",
    "Simulator",
    "load_scenario",
    "random_scene",
    "read_recording",
    "scene_from_dict",
    "scene_to_dict",
    "write_random_sequence",
    "write_recording",
    "write_sequence",
]
