"""``jaxplan surface``: write a built-in substrate surface as a point cloud file (mm)."""

from __future__ import annotations

import argparse

from .args import not_a_file, output_file


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``jaxplan surface NAME --density D [--noise S] [--seed N] --out FILE``."""
    from ..surfaces import SURFACES

    parser = subparsers.add_parser(
        "surface",
        help="write a built-in substrate surface (semi-ellipsoid, cosine, origami, ...) as a point cloud",
        description="Sample a built-in substrate surface area-uniformly, with exact analytic normals, "
        "and write it as a point cloud (.ply, .pcd, .xyz, .xyzn, .csv, .txt). "
        f"Surfaces: {', '.join(sorted(SURFACES))}. All lengths in millimetres.",
    )
    not_a_file(parser.add_argument("name", metavar="NAME", help="surface name, e.g. semi-ellipsoid, cosine, origami"))
    parser.add_argument(
        "--density", type=float, default=None, metavar="D",
        help="points per mm² of true surface area (default: the surface's own default)",
    )
    parser.add_argument("--noise", type=float, default=0.0, metavar="S",
                        help="sigma of isotropic Gaussian point noise, mm (default 0)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    output_file(parser.add_argument("--out", required=True, metavar="FILE", help="output point cloud file"))
    parser.set_defaults(func=func)
    return parser


def func(args) -> int:
    """Build the surface, save it atomically and print a one-line summary. Returns 0."""
    from .._atomic import check_destination
    from ..io import SAVE_EXTENSIONS, save_cloud
    from ..surfaces import make_surface, surface_area

    check_destination(args.out, "file", SAVE_EXTENSIONS, "--out", create_parents=True)
    kwargs = {"noise": args.noise, "seed": args.seed}
    if args.density is not None:
        kwargs["density"] = args.density
    cloud = make_surface(args.name, **kwargs)
    save_cloud(args.out, cloud)
    area = surface_area(args.name, **kwargs)
    measured = cloud.density()
    if area is None:  # a registered surface without a known area: estimate it
        area_txt = f"area ~{cloud.n / measured:.2f} mm² (estimated)"
        dens_txt = f"density {measured:.2f} points/mm² (kNN estimate)"
    else:
        area_txt = f"area {area:.2f} mm²"
        dens_txt = f"density {cloud.n / area:.2f} points/mm² (kNN estimate {measured:.2f})"
    print(f"{args.name}: {cloud.n} points, {area_txt}, {dens_txt} -> {args.out}")
    return 0
