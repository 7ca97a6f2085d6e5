"""Seeded outdoor-scene simulator: RGB, RealSense-like depth, VLP-16-like scans, exact ground truth.

``Simulator(scene, rig)`` ray-casts a static scene (textured ground, background clutter and 1-12
waste items of the four classes) once; ``sim.frame(i)`` adds fresh seeded sensor noise.
Ground-truth depth of an object is the median camera-frame Z of its visible pixels in the
noise-free render (see :mod:`wastedepth.simulate.simulator`).

The package is pure (scene data in, arrays out). Its file I/O lives in :mod:`wastedepth.io`:
scenario files in :mod:`wastedepth.io.scenario`, recorded folders (``docs/recorded_folder.md``) in
:mod:`wastedepth.io.recorded_folder`. Their public names are importable from here too; they are
imported on first use (PEP 562 ``__getattr__``), since those modules import this package.
"""

from importlib import import_module

from wastedepth.simulate.randomize import random_scene
from wastedepth.simulate.scenario import scene_from_dict
from wastedepth.simulate.scene import (
    CLASSES,
    SCENARIO_NAMES,
    CameraPose,
    Clutter,
    Lighting,
    ScenarioError,
    Scene,
    SceneObject,
    scene_to_dict,
)
from wastedepth.simulate.simulator import ObjectTruth, SimFrame, SimRig, Simulator

_IO_NAMES = {
    "load_scenario": "wastedepth.io.scenario",
    "read_recording": "wastedepth.io.recorded_folder",
    "write_random_sequence": "wastedepth.io.recorded_folder",
    "write_recording": "wastedepth.io.recorded_folder",
    "write_sequence": "wastedepth.io.recorded_folder",
}


def __getattr__(name: str):
    if name in _IO_NAMES:
        return getattr(import_module(_IO_NAMES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
