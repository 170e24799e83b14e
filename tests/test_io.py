"""Point cloud / mesh file I/O: round trips, mesh sampling, errors, real scans (mm)."""

from pathlib import Path

import numpy as np
import pytest

from jaxplan.cloud import PointCloud
from jaxplan.errors import JaxplanError
from jaxplan.io import LOAD_EXTENSIONS, load_cloud, save_cloud


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    n = 300
    pts = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.normal(0, 0.3, n)])
    nrm = np.column_stack([rng.normal(0, 0.2, (n, 2)), np.ones(n)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return PointCloud(
        pts,
        normals=nrm,
        colors=rng.random((n, 3)),
        fields={"label": (np.arange(n) % 5).astype(np.int64), "curvature": rng.random(n)},
    )


def _no_temporaries(folder):
    assert not [p for p in Path(folder).iterdir() if p.name.startswith(".")]


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("ext", [".ply", ".pcd"])
def test_binary_round_trip_keeps_everything(tmp_path, cloud, ext):
    f = tmp_path / f"c{ext}"
    save_cloud(f, cloud)
    back = load_cloud(f)
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_allclose(back.normals, cloud.normals, rtol=0, atol=1e-15)  # renormalised on load
    np.testing.assert_allclose(back.colors, cloud.colors, atol=0.5 / 255 + 1e-12)  # 8-bit RGB
    assert set(back.fields) == {"label", "curvature"}
    assert np.issubdtype(back.fields["label"].dtype, np.integer)
    np.testing.assert_array_equal(back.fields["label"], cloud.fields["label"])
    np.testing.assert_array_equal(back.fields["curvature"], cloud.fields["curvature"])
    _no_temporaries(tmp_path)


@pytest.mark.parametrize("ext", [".csv", ".txt"])
def test_text_round_trip_is_exact(tmp_path, cloud, ext):
    f = tmp_path / f"c{ext}"
    save_cloud(f, cloud)
    assert f.read_text().splitlines()[0].replace(" ", ",") == "x,y,z,nx,ny,nz,r,g,b,label,curvature"
    back = load_cloud(f)
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_allclose(back.normals, cloud.normals, rtol=0, atol=1e-15)  # renormalised on load
    np.testing.assert_array_equal(back.colors, cloud.colors)
    assert back.fields["label"].dtype == np.int64
    np.testing.assert_array_equal(back.fields["label"], cloud.fields["label"])
    np.testing.assert_array_equal(back.fields["curvature"], cloud.fields["curvature"])


def test_xyz_and_xyzn_round_trip(tmp_path, cloud):
    save_cloud(tmp_path / "c.xyz", cloud)
    back = load_cloud(tmp_path / "c.xyz")
    np.testing.assert_allclose(back.points, cloud.points, atol=1e-9)  # open3d writes ~10 decimals
    assert back.normals is None and back.colors is None
    save_cloud(tmp_path / "c.xyzn", cloud)
    back = load_cloud(tmp_path / "c.xyzn")
    np.testing.assert_allclose(back.points, cloud.points, atol=1e-9)
    np.testing.assert_allclose(back.normals, cloud.normals, atol=1e-9)
    with pytest.raises(JaxplanError, match="normals"):
        save_cloud(tmp_path / "d.xyzn", PointCloud(cloud.points))


def test_bool_and_int64_fields_survive_ply(tmp_path, cloud):
    c = PointCloud(cloud.points, fields={"inside": cloud.points[:, 0] > 0, "big": np.full(cloud.n, 7, np.int64)})
    save_cloud(tmp_path / "f.ply", c)
    back = load_cloud(tmp_path / "f.ply")
    np.testing.assert_array_equal(back.fields["inside"].astype(bool), c.fields["inside"])
    np.testing.assert_array_equal(back.fields["big"], 7)


def test_plain_csv_and_whitespace(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5], [2, 0, 1], [0, 2, 1], [2, 2, 2.0]])
    f = tmp_path / "a.txt"
    f.write_text("\n".join(" ".join(map(str, p)) for p in pts) + "\n")
    np.testing.assert_array_equal(load_cloud(f).points, pts)
    g = tmp_path / "b.csv"
    rows = [",".join(map(str, list(p) + [0, 0, 1])) for p in pts]
    g.write_text("X, Y, Z, NX, NY, NZ\n" + "\n".join(rows) + "\n")
    back = load_cloud(g)
    np.testing.assert_array_equal(back.points, pts)
    np.testing.assert_array_equal(back.normals, np.tile([0, 0, 1.0], (7, 1)))
    h = tmp_path / "c.csv"
    h.write_text("\n".join(rows) + "\n")  # 6 columns, no header: x y z nx ny nz
    np.testing.assert_array_equal(load_cloud(h).normals, np.tile([0, 0, 1.0], (7, 1)))


def test_ply_uint8_colours_become_unit_floats(tmp_path, cloud):
    import open3d as o3d
    import open3d.core as o3c

    t = o3d.t.geometry.PointCloud()
    t.point.positions = o3c.Tensor(cloud.points.astype(np.float32))
    rgb = (np.arange(cloud.n * 3) % 256).astype(np.uint8).reshape(-1, 3)
    t.point.colors = o3c.Tensor(rgb)
    o3d.t.io.write_point_cloud(str(tmp_path / "u.ply"), t)
    back = load_cloud(tmp_path / "u.ply")
    assert back.points.dtype == np.float64
    np.testing.assert_allclose(back.colors, rgb / 255.0)


# ------------------------------------------------------------------ meshes
def _grid_mesh(nx=6, ny=5, z=1.5):
    import open3d as o3d

    xs, ys = np.meshgrid(np.linspace(0, 10, nx), np.linspace(0, 8, ny), indexing="ij")
    v = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])
    tri = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            tri += [[a, b, c], [a, c, d]]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(np.array(tri)))
    mesh.compute_triangle_normals()
    return mesh


@pytest.mark.parametrize("ext", [".stl", ".obj", ".ply"])
def test_mesh_files_are_sampled_at_density(tmp_path, ext):
    import open3d as o3d

    f = tmp_path / f"m{ext}"
    assert o3d.io.write_triangle_mesh(str(f), _grid_mesh())
    c = load_cloud(f, mesh_density=12.0)
    assert c.n == round(12.0 * 80.0)  # 10 x 8 mm flat sheet
    np.testing.assert_allclose(c.points[:, 2], 1.5)
    assert c.points[:, 0].min() >= 0 and c.points[:, 0].max() <= 10
    np.testing.assert_allclose(c.normals, np.tile([0, 0, 1.0], (c.n, 1)), atol=1e-12)
    assert c.density() == pytest.approx(12.0, rel=0.1)
    assert load_cloud(f).n == round(20.0 * 80.0)  # default mesh density


# ------------------------------------------------------------------ errors
def test_missing_and_unknown(tmp_path):
    with pytest.raises(JaxplanError, match="no such file"):
        load_cloud(tmp_path / "nope.ply")
    with pytest.raises(JaxplanError, match="not a file"):
        load_cloud(tmp_path)
    (tmp_path / "a.vtk").write_text("x")
    with pytest.raises(JaxplanError, match=r"\.pcd") as exc:  # lists the supported ones
        load_cloud(tmp_path / "a.vtk")
    assert "\n" not in str(exc.value)
    for ext in LOAD_EXTENSIONS:
        assert ext in str(exc.value)
    with pytest.raises(JaxplanError, match=r"\.csv"):
        save_cloud(tmp_path / "a.vtk", PointCloud(np.random.default_rng(0).random((10, 3))))
    assert (tmp_path / "a.vtk").read_text() == "x"  # untouched


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".xyz", ".xyzn", ".pts", ".stl", ".obj", ".csv"])
def test_garbage_files(tmp_path, ext):
    f = tmp_path / f"bad{ext}"
    f.write_bytes(b"hello world\nthis is not a point cloud\n")
    with pytest.raises(JaxplanError) as exc:
        load_cloud(f)
    assert "\n" not in str(exc.value)


def test_empty_point_files(tmp_path, cloud):
    f = tmp_path / "empty.pcd"
    f.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
                 "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA ascii\n")
    with pytest.raises(JaxplanError, match="no points"):
        load_cloud(f)
    g = tmp_path / "empty.xyz"
    g.write_text("")
    with pytest.raises(JaxplanError, match="no points"):
        load_cloud(g)


@pytest.mark.parametrize(
    "text,match",
    [
        ("1 2\n3 4\n5 6\n", "3 .* or 6"),  # wrong column count
        ("1 2 3 4\n5 6 7 8\n", "3 .* or 6"),
        ("1 2 3\n4 5\n", "expected 3 columns"),  # ragged
        ("a,b,c\n1,2,3\n", "x, y and z"),  # header without x y z
        ("x,y,z\n" + "0,0,0\n1,0,0\n0,1,0\n1,1,nan\n2,0,1\n0,2,1\n3,3,3\n", "NaN"),
        ("x y z\n" + "0 0 0\n1 0 0\n0 1 0\n1 1 inf\n2 0 1\n0 2 1\n3 3 3\n", "infinite"),
        ("x,y,z\n1,2,oops\n", "not a number"),
        ("x,y,z\n", "no points"),
        ("0 0 0\n1 1 1\n", "at least 6"),
    ],
)
def test_bad_text_clouds(tmp_path, text, match):
    f = tmp_path / "p.csv"
    f.write_text(text)
    with pytest.raises(JaxplanError, match=match):
        load_cloud(f)


def test_nan_in_binary_cloud_is_reported(tmp_path, cloud):
    import open3d as o3d
    import open3d.core as o3c

    pts = cloud.points.copy()
    pts[3, 1] = np.nan
    t = o3d.t.geometry.PointCloud()
    t.point.positions = o3c.Tensor(pts)
    o3d.t.io.write_point_cloud(str(tmp_path / "nan.ply"), t)
    with pytest.raises(JaxplanError, match="NaN"):
        load_cloud(tmp_path / "nan.ply")


def test_bad_mesh_density_and_fields(tmp_path, cloud):
    import open3d as o3d

    f = tmp_path / "m.obj"
    o3d.io.write_triangle_mesh(str(f), _grid_mesh())
    for d in (0, -1, float("nan"), "x", 1e12):
        with pytest.raises(JaxplanError):
            load_cloud(f, mesh_density=d)
    for fields in ({"bad name": np.zeros(cloud.n)}, {"x": np.zeros(cloud.n)}, {"v": np.zeros((cloud.n, 2))},
                   {"s": np.array(["a"] * cloud.n)}):
        with pytest.raises(JaxplanError):
            save_cloud(tmp_path / "o.ply", PointCloud(cloud.points, fields=fields))
    assert not (tmp_path / "o.ply").exists()
    _no_temporaries(tmp_path)


# ------------------------------------------------------------------ real scans
@pytest.mark.parametrize("name,n", [("arm-phantom-2-wounds.pcd", 18689), ("skin-phantom-6-wounds.pcd", 34043)])
def test_real_scans_load_with_colours_and_normals(name, n, real_scan_path):
    c = load_cloud(real_scan_path(name))
    assert c.n == n
    assert c.colors is not None and 0.0 <= c.colors.min() and c.colors.max() <= 1.0 and c.colors.max() > 0.5
    np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-6)
    assert "curvature" in c.fields and c.fields["curvature"].shape == (n,)
    assert 300.0 < c.points[:, 2].min() and c.points[:, 2].max() < 440.0  # mm from the scanner


def test_truncated_binary_ply(tmp_path, cloud):
    f = tmp_path / "t.ply"
    save_cloud(f, cloud)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) - 100])
    with pytest.raises(JaxplanError, match="truncated"):
        load_cloud(f)
