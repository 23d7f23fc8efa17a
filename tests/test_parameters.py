import math

import numpy as np
import pytest

from asefilm import ParameterError, Parameters, units


def test_paper_defaults():
    p = Parameters()
    assert (p.R, p.Rc, p.Lmax, p.E0, p.Ec, p.eta0) == (0.8, 0.5, 3.6, 300.0, 3.0e4, 2.0)
    assert p.L0 == pytest.approx(1.0)
    assert p.gamma_spread == 0.2
    # the paper's doubling time, 45 min, from its formula
    assert p.doubling_time == pytest.approx(2700.0, rel=1e-12)
    assert p.gamma0 == pytest.approx(math.log(14 / 6.2) / 2700, rel=1e-12)
    assert p.force_noise_amplitude == pytest.approx(1e-7 * 300 * 0.64)
    assert p.torque_noise_amplitude == pytest.approx(1e-7 * 300 * 0.512)


def test_units_from_si():
    assert 2e-6 * units.Pa_s_m == pytest.approx(2.0)          # eta0
    assert 1.2e-1 * units.N_per_m == pytest.approx(1.2e5)     # k_r upper end
    assert 30 * units.kPa == pytest.approx(3e4)
    assert 1e-18 * units.J == pytest.approx(1.0)


def test_dict_round_trip():
    p = Parameters(E0=500.0, Rc=0.4)
    q = Parameters.from_dict(p.to_dict())
    assert q == p
    assert set(p.to_dict()) == {"R", "Rc", "Lmax", "E0", "Ec", "eta0", "gamma0",
                                "gamma_spread", "noise_force", "noise_torque", "gamma_cg",
                                "Sigma0", "adhesion_width", "eta1", "E1", "Sigma1",
                                "closest_point_eps"}


def test_closest_point_eps_is_zero_or_at_least_1e_9():
    assert Parameters(closest_point_eps=0.0).closest_point_eps == 0.0
    assert Parameters(closest_point_eps=1e-9).closest_point_eps == 1e-9
    with pytest.raises(ParameterError, match=r"closest_point_eps = 1e-10 must be 0 .* or in "
                                             r"\[1e-9, 1e-2\)"):
        Parameters(closest_point_eps=1e-10)
    with pytest.raises(ParameterError, match="closest_point_eps"):
        Parameters(closest_point_eps=-1e-5)
    with pytest.raises(ParameterError, match="closest_point_eps"):
        Parameters(closest_point_eps=0.1)


@pytest.mark.parametrize("kw, msg", [
    ({"R": -1.0}, "Parameters.R (cell radius, um) = -1.0 is outside the allowed range (0.0, inf)"),
    ({"E0": float("nan")}, "Parameters.E0 must be finite, got nan"),
    ({"Rc": 0.9}, "Parameters.Rc = 0.9 must be smaller than Parameters.R = 0.8 (0 < Rc < R)"),
    ({"Lmax": 1.5}, "Parameters.Lmax = 1.5 must exceed 2 R = 1.6 so that daughters have "
                    "L0 = Lmax/2 - R > 0 (Lmax > 2 L0 > 0)"),
    ({"Ec": 100.0}, "Parameters.Ec = 100.0 must be at least Parameters.E0 = 300.0 "
                    "(the core is stiffer than the shell)"),
    ({"gamma_spread": 1.5}, "Parameters.gamma_spread (relative spread of growth rates, 1) = 1.5 "
                            "is outside the allowed range [0.0, 1.0)"),
    ({"eta0": "2"}, "Parameters.eta0 must be a real number, got '2' of type str"),
])
def test_invalid_values_are_named(kw, msg):
    with pytest.raises(ParameterError) as exc:
        Parameters(**kw)
    assert str(exc.value) == msg


def test_unknown_names_are_errors():
    with pytest.raises(ParameterError, match=r"unknown parameter name\(s\) \['E_0'\]"):
        Parameters().replace(E_0=1.0)
    with pytest.raises(ParameterError, match=r"unknown parameter name\(s\) \['foo'\]"):
        Parameters.from_dict({"foo": 1.0})
    with pytest.raises(TypeError):
        Parameters(E_0=1.0)


@pytest.mark.parametrize("value, shown", [
    (True, "True of type bool"),
    ("500", "'500' of type str"),
    ("abc", "'abc' of type str"),
    (None, "None of type NoneType"),
    ([1.0], "[1.0] of type list"),
])
def test_from_dict_checks_values_like_the_constructor(value, shown):
    # from_dict used to call float(v) first: True became 1.0, "500" 500.0, and
    # "abc", None, [1.0] gave bare float() errors that named no field
    with pytest.raises(ParameterError) as exc:
        Parameters.from_dict({"E0": value})
    assert str(exc.value) == f"Parameters.E0 must be a real number, got {shown}"


def test_numpy_numbers_are_real_numbers_but_numpy_bools_are_not():
    p = Parameters(E0=np.int64(500), gamma_spread=np.float32(0.25), eta0=np.float64(3.0))
    assert (p.E0, p.gamma_spread, p.eta0) == (500.0, 0.25, 3.0)
    assert all(type(v) is float for v in p.to_dict().values())
    assert Parameters.from_dict({"E0": np.int32(400)}) == Parameters(E0=400.0)
    with pytest.raises(ParameterError, match=r"^Parameters.R must be a real number, got True"):
        Parameters.from_dict({"R": True})
    for bad in (np.bool_(True), np.array(500.0)):
        with pytest.raises(ParameterError, match=r"^Parameters.E0 must be a real number, got "):
            Parameters(E0=bad)
