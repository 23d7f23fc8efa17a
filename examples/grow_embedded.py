"""G-I: grow a biofilm embedded in a soft (300 Pa) and a stiff (30 kPa) gel.

    python examples/grow_embedded.py --cells 60

Writes runs/embedded-<E>Pa.h5 (H5MD) and runs/embedded-<E>Pa-final.xyz
(extended XYZ for OVITO); analyse with ``asefilm analyze runs/embedded-300Pa.h5
--output runs/embedded-300Pa``.
"""
from _common import grow, parser

from asefilm import scenes


def main():
    args = parser(__doc__.splitlines()[0]).parse_args()
    for E in args.moduli:
        atoms = scenes.embedded(seed=args.seed, gel_extent=args.gel_extent, E_gel=E,
                                far_field=args.far_field or None)
        grow(atoms, f"embedded-{E:g}Pa", args)


if __name__ == "__main__":
    main()
