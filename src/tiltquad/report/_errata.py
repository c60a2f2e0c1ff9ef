"""The errata of the source document as data: one row per printed equation (docs/model.md, section 3).

Kept as data so that the report (and anything else) can show the table without the docs folder,
which an installed package does not have. ``tests/test_report.py`` checks that these rows equal the
table in docs/model.md, so the two cannot drift apart.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Erratum", "ERRATA", "errata_rows"]


class Erratum(NamedTuple):
    """One row: equation number(s), whether tiltquad uses it as printed, the finding (Markdown with
    ``$...$`` LaTeX), and the tests that demonstrate it (Markdown with ``code`` spans)."""

    eq: str
    used: str
    finding: str
    tests: str


ERRATA: tuple[Erratum, ...] = (
    Erratum(
        eq='1, 2',
        used='yes',
        finding=r"$m(\dot{\mathbf v} + \boldsymbol\omega\times\mathbf v) = \mathbf F$, correct",
        tests='`test_symbolic.py::test_printed_equation_holds`; `test_model.py::test_free_fall_inertial_acceleration_is_minus_g`',
    ),
    Erratum(
        eq='3',
        used='yes',
        finding=r"$\sum k_p\Omega_i^2\mathbf n_i$, correct",
        tests='`test_symbolic.py::test_printed_equation_holds`; `test_model.py::test_zero_tilt_matches_plus_quadrotor`',
    ),
    Erratum(
        eq='4',
        used='yes, generalized',
        finding='drag on the air-relative velocity (wind)',
        tests='`test_model.py::test_wind_acts_through_relative_velocity`',
    ),
    Erratum(
        eq='5',
        used='no (typesetting)',
        finding='unbalanced parenthesis; intended form $R^T[0,0,-mg]^T$ for $R = R_zR_yR_x$, not for the printed eq. 18',
        tests='`test_errata.py::test_eq5_gravity_is_zyx_weight_not_printed_eq18`; `test_model.py::test_gravity_is_rotated_weight`',
    ),
    Erratum(
        eq='6',
        used='no',
        finding='all three coupling signs wrong',
        tests='`test_errata.py::test_eq6_printed_signs_break_angular_momentum_conservation`; `test_symbolic.py::test_eq6_printed_signs_of_the_gyroscopic_coupling_are_wrong`; `test_model.py::test_torque_free_tumbling_conserves_energy_and_momentum`',
    ),
    Erratum(
        eq='7',
        used='yes',
        finding=r"$\sum\mathbf r_i\times k_p\Omega_i^2\mathbf n_i$, correct; $z$ moment exactly 0",
        tests='`test_symbolic.py::test_printed_equation_holds`; `test_model.py::test_zero_tilt_matches_plus_quadrotor`',
    ),
    Erratum(
        eq='8–11',
        used='yes (structure)',
        finding=r"$H = 0$ under the source's $\dot\Omega = \dot\alpha = 0$",
        tests='`test_symbolic.py::test_eqs9_to_11_and_8` (assumption; see section 4)',
    ),
    Erratum(
        eq='12–14',
        used='no',
        finding=r"dimensionally inconsistent term, wrong signs; derived as $-\boldsymbol\omega\times\mathbf h$",
        tests='`test_errata.py::test_eq12_14_printed_gyroscopic_breaks_momentum_conservation`; `test_symbolic.py::test_eqs12_to_14_printed_differ_from_minus_omega_cross_h`; `test_model.py::test_spinning_rotors_conserve_total_angular_momentum`',
    ),
    Erratum(
        eq='15',
        used='yes, generalized',
        finding="correct for the source's spin directions; tiltquad's form holds for any sign",
        tests='`test_errata.py::test_eq15_printed_matches_for_the_source_spins`; `test_symbolic.py::test_eq15_rotor_drag_holds_for_the_source_spins`',
    ),
    Erratum(
        eq='16',
        used='no',
        finding=r"$W_{23}$ printed $\cos\phi\cos\theta$, should be $\sin\phi\cos\theta$",
        tests='`test_errata.py::test_eq16_printed_kinematics_contradict_rotation`; `test_symbolic.py::test_eq16_printed_row_two_has_cos_phi_for_sin_phi`; `test_model.py::test_euler_kinematics_match_rotation_derivative`',
    ),
    Erratum(
        eq='17',
        used='yes',
        finding=r"$\dot{\mathbf p}_E = R\mathbf v$, correct",
        tests='`test_model.py::test_free_fall_inertial_acceleration_is_minus_g`',
    ),
    Erratum(
        eq='18',
        used='no',
        finding='factors in the wrong order: printed $R_xR_yR_z$, correct $R_zR_yR_x$',
        tests='`test_errata.py::test_eq18_printed_order_contradicts_eq5_and_eq16`; `test_symbolic.py::test_eq18_printed_factor_order_is_reversed`; `test_model.py::test_rotation_matrix_is_orthonormal`',
    ),
    Erratum(
        eq='19, 20',
        used='yes',
        finding=r"reduced state = full state without $r, \psi$; an exact block only at the level hover",
        tests='`test_linearize.py::test_reduced_is_the_subblock_at_level_hover`; `test_linearize.py::test_reduced_layout_refused_where_r_psi_couple`',
    ),
)


def errata_rows() -> tuple[Erratum, ...]:
    """The errata rows (:data:`ERRATA`)."""
    return ERRATA
