"""The murine-back wound model (lengths in mm)."""

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.murine import WOUNDS, murine_back, skin_z, surface_z


@pytest.fixture(scope="module")
def model():
    return murine_back(density=2.0, noise=0.02, seed=1)


def test_four_labelled_wounds_of_different_depths(model):
    cloud, info = model
    lab = cloud.fields["label"]
    assert sorted(set(lab.tolist())) == [0, 1, 2, 3, 4]
    depths = [w["depth_mm"] for w in info["wounds"]]
    assert len(set(depths)) == 4
    layers = {w["label"]: w["layers_1mm"] for w in info["wounds"]}
    assert layers[1] == 5 and layers[3] == 1  # about five 1 mm layers; a single layer
    areas = [w["area_mm2"] for w in info["wounds"]]
    assert len(set(np.round(areas))) == 4 and min(areas) > 50


def test_points_lie_on_the_surface_and_wounds_below_the_skin(model):
    cloud, info = model
    p, lab = cloud.points, cloud.fields["label"]
    dz = p[:, 2] - surface_z(p[:, 0], p[:, 1])
    assert np.abs(dz * cloud.normals[:, 2]).max() < 0.02 * 6  # noise along the normal, sigma 0.02 mm
    healthy = lab == 0
    assert np.abs((p[healthy, 2] - skin_z(p[healthy, 0], p[healthy, 1])) * cloud.normals[healthy, 2]).max() < 0.15
    for w in WOUNDS:
        m = lab == w.label
        below = skin_z(p[m, 0], p[m, 1]) - p[m, 2]
        assert below.max() == pytest.approx(w.depth, abs=0.3)
        assert np.all(w.rho(p[m, 0], p[m, 1]) < 1.0)
    # the true undamaged skin is returned as a callable and a cloud
    sk = info["skin_cloud"].points
    assert np.abs(sk[:, 2] - info["skin_z"](sk[:, 0], sk[:, 1])).max() < 1e-9


def test_density_and_normals(model):
    cloud, _ = model
    assert cloud.density() == pytest.approx(2.0, rel=0.25)
    assert np.all(cloud.normals[:, 2] > 0)  # away from the tissue, +z


def test_bad_parameters():
    with pytest.raises(JaxplanError, match="density"):
        murine_back(density=0)
    with pytest.raises(JaxplanError, match="noise"):
        murine_back(density=1, noise=-1)


def test_register_and_ply_round_trip(tmp_path):
    from jaxplan import surfaces
    from jaxplan.fill.select import select_wounds
    from jaxplan.io import load_cloud, save_cloud

    cloud = surfaces.make_surface("murine-back", density=1.0, seed=3)
    path = tmp_path / "back.ply"
    save_cloud(path, cloud)
    back = load_cloud(path)
    assert np.array_equal(np.rint(back.fields["label"]).astype(int), cloud.fields["label"])
    wounds, _ = select_wounds(back)
    assert [w.label for w in wounds] == [1, 2, 3, 4]


def test_forearm_model_truth():
    """The forearm (the curved arm-like model of the closed loop): healthy points on the tapered elliptical
    cylinder, each wound as deep as its spec below it, the flank sloping 42-53 degrees at the sampled edge,
    wound 2 on the flank; built by name too."""
    from jaxplan.murine import ARM_HALF_Y, ARM_WOUNDS, arm_radius, arm_skin_z, forearm
    from jaxplan.surfaces import make_surface

    cloud, info = forearm(density=1.0, noise=0.0)
    P, lab = cloud.points, cloud.fields["label"]
    h = lab == 0
    assert np.abs(P[h, 2] - arm_skin_z(P[h, 0], P[h, 1])).max() < 1e-9
    for w in ARM_WOUNDS:
        m = lab == w.label
        depth = arm_skin_z(P[m, 0], P[m, 1]) - P[m, 2]
        assert abs(depth.max() - w.depth) < 0.05, (w.label, depth.max())
    assert [d["layers_1mm"] for d in info["wounds"]] == [4, 3]
    for x in (-70.0, 70.0):  # the slope at the sampled edge: atan of dz/dy, analytic
        ry = arm_radius(x)
        q = ARM_HALF_Y / ry
        slope = np.degrees(np.arctan(0.85 * q / np.sqrt(1 - q * q)))
        assert 41.0 < slope < 54.0
    f = P[lab == 2]
    rise = float(arm_skin_z(28.0, -11.5) - arm_skin_z(28.0, -12.5))  # over 1 mm across wound 2's centre
    assert np.degrees(np.arctan(rise)) > 10.0
    assert f[:, 2].mean() < -2.0  # the flank lies well below the top line
    assert make_surface("forearm", density=0.5).n > 1000
