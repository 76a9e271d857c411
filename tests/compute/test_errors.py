"""Bad parameters raise compute.errors.InvalidParameter (a ValueError too), with a message naming them."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.blockers import spheres as blockers
from terrashade.compute.errors import ComputeError, InvalidParameter
from terrashade.compute.geometry import Grid, check_directions, check_height, effective_radius
from terrashade.compute.horizon import multires
from terrashade.compute.pipeline import terrain
from terrashade.compute.runtime import backend
from terrashade.compute.sh import exp
from terrashade.compute.shading import lighting, shade as shading
from terrashade.compute.shading.sun import SunPosition

BAD = {
    "terrain params: horizon mode": (lambda: terrain.TerrainParams(horizon="fastest"), "horizon mode"),
    "terrain params: eps": (lambda: terrain.TerrainParams(eps=1.5), "eps"),
    "terrain params: radius": (lambda: terrain.TerrainParams(radius_m=-3.0), "radius"),
    "terrain params: directions": (lambda: terrain.TerrainParams(directions=0), "directions"),
    "terrain params: refraction": (lambda: terrain.TerrainParams(refraction=1.0), "refraction"),
    "material: albedo": (lambda: shading.Material(albedo=1.5), "albedo"),
    "material: glossy": (lambda: shading.Material(glossy="mirror"), "glossy"),
    "material: phong exponent": (lambda: shading.Material(specular=0.2, phong_exponent=0.5), "Phong exponent"),
    "march schedule": (lambda: multires.MarchSchedule(samples_per_octave=0), "samples per octave"),
    "march schedule: pyramid": (lambda: multires.MarchSchedule(pyramid="median"), "pyramid kind"),
    "check_height: 1-D": (lambda: check_height(np.zeros(5), Grid.regular(5, 1.0)), "2-D"),
    "check_height: grid": (lambda: check_height(np.zeros((5, 5)), Grid.regular(4, 1.0)), "grid"),
    "check_directions": (lambda: check_directions(5000), "directions"),
    "effective radius": (lambda: effective_radius(-0.1), "refraction"),
    "backend name": (lambda: backend.select("cuda"), "unknown backend"),
    "sh_exp method": (lambda: exp.sh_exp(np.zeros(16), "taylor"), "unknown method"),
    "spheres": (lambda: blockers.check_spheres(np.zeros((2, 3))), "spheres"),
    "cast output": (lambda: backend.NumpyBackend().cast(np.zeros((4, 4)), Grid.regular(4, 1.0), np.zeros((16, 4, 4)),
                                                         np.zeros((0, 4)), "shade"), "output"),
    "terrain product": (lambda: backend.NumpyBackend().terrain(np.zeros((4, 4)), Grid.regular(4, 1.0), "slope",
                                                               terrain.TerrainParams()), "unknown product"),
    "blocker product": (lambda: backend.NumpyBackend().terrain(np.zeros((4, 4)), Grid.regular(4, 1.0), "horizon",
                                                               terrain.TerrainParams(), spheres=np.zeros((0, 4))),
                        "blockers apply"),
    "sun position": (lambda: SunPosition(0.0, 95.0), "elevation"),
    "sky name": (lambda: lighting.parse_sky("cie:99"), "CIE sky type"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_parameters_raise_invalid_parameter(case: str) -> None:
    make, words = BAD[case]
    with pytest.raises(InvalidParameter, match=words) as err:
        make()
    assert isinstance(err.value, ValueError) and isinstance(err.value, ComputeError)

