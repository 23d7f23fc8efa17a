"""The paper's numerical experiments on G-II biofilms, small: adhesion knock-outs,
a soft gel cylinder, and lateral biaxial compression of the gel.

The soft cylinder is the paper's (radius 20 um), in a box at least 46 um wide.

    python examples/numerical_experiments.py --cells 30

Each run writes runs/<name>.h5.
"""
from _common import grow, parser

from asefilm import scenes
from asefilm.gel import GelParameters


def main():
    ap = parser(__doc__.splitlines()[0], cells=30, with_moduli=False)
    ap.add_argument("--height", type=float, default=10.0)
    ap.add_argument("--compress-at", type=float, default=4.0,
                    help="growth time (h) of the lateral compression (paper: ~11 h at 4500 cells)")
    args = ap.parse_args()
    ext = (args.gel_extent, args.gel_extent, args.height)
    for ko in ("substrate", "gel", "both"):
        grow(scenes.sandwiched(seed=args.seed, gel_extent=ext, E_gel=1e4, knockout=ko,
                               far_field=args.far_field or None),
             f"knockout-{ko}", args)
    # the paper's soft cylinder (radius 20 um) must stay inside the anchored
    # boundary layer: a box wider than 2 (20 um + anchor_width)
    side = max(args.gel_extent,
               2 * (scenes.SOFT_CYLINDER_RADIUS + GelParameters().anchor_width) + 2.0)
    grow(scenes.sandwiched(seed=args.seed, gel_extent=(side, side, args.height), E_gel=2e4,
                           soft_cylinder=10.0, far_field=args.far_field or None),
         "soft-cylinder", args)
    atoms = scenes.sandwiched(seed=args.seed, gel_extent=ext, E_gel=1e4)  # all gel moves
    squeeze = scenes.LateralCompression(atoms, strain=0.2, time=args.compress_at * 3600, ramp=60.0)
    grow(atoms, "lateral-compression", args, callbacks=[squeeze])

if __name__ == "__main__":
    main()
