"""G-II: grow a biofilm between glass and a soft (300 Pa) and a stiff (30 kPa) gel.

    python examples/grow_sandwiched.py --cells 60

Writes runs/sandwiched-<E>Pa.h5 and runs/sandwiched-<E>Pa-final.xyz; analyse
with ``asefilm analyze runs/sandwiched-300Pa.h5 --output DIR --substrate``.

The default gel is a slab 10 um high (``--height``): thinner than the
elastic far field on the glass stands for, so its whole gel moves (a warning
says so); a gel at least ``2 max(2.2 a, a + 4.6 um)`` high keeps the far
field's moving half ball (README "The far field on the glass").
"""
from _common import grow, parser

from asefilm import scenes


def main():
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--height", type=float, default=10.0, help="gel height above the glass (um)")
    args = ap.parse_args()
    for E in args.moduli:
        atoms = scenes.sandwiched(seed=args.seed, E_gel=E, far_field=args.far_field or None,
                                  gel_extent=(args.gel_extent, args.gel_extent, args.height))
        grow(atoms, f"sandwiched-{E:g}Pa", args)


if __name__ == "__main__":
    main()
