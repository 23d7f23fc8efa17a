"""The unit system of asefilm and conversions from SI.

Every dimensional number in asefilm is in one system:

========  =====================  ==========================
quantity  unit                   SI value of one unit
========  =====================  ==========================
length    um (micrometre)        1e-6 m
time      s (second)             1 s
force     pN (piconewton)        1e-12 N
stress    pN/um^2 = Pa           1 Pa
energy    pN um                  1e-18 J
drag      pN s/um                1e-6 N s/m
rot. drag pN s um                1e-18 N s m
========  =====================  ==========================

To convert a value given in SI, multiply by the SI constant below; to convert
back, divide.  ASE helpers that assume eV and Angstrom (``MDLogger``,
temperatures, default masses) are never used for numbers.

Examples
--------
>>> from asefilm import units
>>> 2e-6 * units.Pa_s_m      # eta0 of the paper, Pa s m -> pN s/um
2.0
>>> 1.2e-1 * units.N_per_m   # k_r, N/m -> pN/um
120000.0
"""

#: one metre in um
m = 1e6
#: one micrometre in um
um = 1.0
#: one second in s
s = 1.0
#: one minute in s
minute = 60.0
#: one hour in s
hour = 3600.0
#: one newton in pN
N = 1e12
#: one piconewton in pN
pN = 1.0
#: one pascal in pN/um^2
Pa = N / m**2
#: one kilopascal in pN/um^2
kPa = 1e3 * Pa
#: one joule in pN um
J = N * m
#: one N/m (spring constant, surface energy) in pN/um
N_per_m = N / m
#: one Pa s m (translational drag per unit velocity as printed) in pN s/um
Pa_s_m = Pa * m
#: one Pa s (viscosity) in pN s/um^2
Pa_s = Pa

#: the unit strings written to files, per kind of quantity
UNIT_STRINGS = {
    "length": "um",
    "time": "s",
    "force": "pN",
    "stress": "Pa",
    "energy": "pN um",
    "velocity": "um s-1",
    "angular_velocity": "s-1",
    "rate": "s-1",
    "torque": "pN um",
}
