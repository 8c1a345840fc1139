"""Seed 003: Sontag's universal formula with the LQ-CLF (Peterson et al. 2006).

Design (at start-up, from the model): the equilibrium at the target (Sec. III,
``F_mag = k_s (l - z_eq)``), its linearisation A (Eq. (9), central differences
of ``model.derivatives``: the printed A of Sec. VI is off by a factor 2, see
``tests/test_clf.py``), ``B = g = [0 0 1]^T`` (Eq. (10)), ``P`` of the
algebraic Riccati equation with ``Q`` of Table II and ``R = 1`` (Eq. (12),
python-control ``lqr``).  Per sample, Sontag's formula (Sec. V-A) on the CLF
``V = x^T P x`` (Eq. (8)) with the full nonlinear ``f(x)`` of Eq. (2)
(evaluated by ``model.derivatives``, so the other coil's measured flux enters
too), the saturation logic of Eq. (19), the velocity observer of Sec. VII
and flux from current and position (Eq. (20)) when no flux is measured.  The
paper integrates its observer by Euler at 20 kHz; here it is discretised
with a first-order hold (python-control ``sample_system``), so the estimate
at a sample uses that sample, with about 1/40 of Euler's velocity error at
10 kHz during the braked release.

Event (Sec. V-B): the releasing (upper) coil gets ``release_voltage``
(-30 V of 180 V) until the armature moved 0.1 mm; for a hover target below
mid-position then the full supply until it moved 2 mm ('preset' phase), then
0 V and, once the estimated velocity has reached zero, ``V_u = -5e3 lambda_u``
(Eq. (16)).  Hovering above mid-position uses the upper coil (Sec. II): the
design runs in the mirror image (y -> -y, coils swapped), which needs a
symmetric model (checked).  Landing (``hover_lift`` None or 0) targets the
lower seat (no braking, it needs the spring energy) and holds the armature
with :func:`emv_controller.base.hold_voltage` once landed.

Models: designed for ``peterson2006`` (the paper's model).  Nothing but the
Table II weights is specific to it: the equilibrium, A, f(x) and g(x) come from
``model.derivatives`` (g(x) numerically when the coil state is a current, as
in ``chung2007``, whose flux weight is converted to current units), so the
core runs on every model whose equilibrium voltage fits the supply (checked at
design): ``hoffmann2003`` lands softly, but its exponential force law needs
more than 200 V to hover beyond about 0.7 mm from a coil;
``hoffmann2003_printed`` cannot even hold the seat (235.7 V); ``chung2007``
hovers, but its landing is hard (the CLF linearised at the seat, where its
force grows like 1/gap^2, pulls far too early).
"""

import math

import control
import numpy as np

from emv_controller.base import EventController, float_rows, hold_voltage, landed
from emv_controller.linearise import linearise_at_contact

__all__ = ['LANDING_Q', 'SontagController', 'TABLE_II', 'sontag_formula', 'saturation_logic',
           'table_ii_q']

#: Table II: gap to the acting coil (m, of the paper's l = 4 mm) -> diag(Q)
TABLE_II = ((1.0e-3, (1.0e6, 4.7e4, 1.0e7)),
            (2.0e-3, (1.0e6, 6.6e4, 1.0e7)),
            (3.0e-3, (1.0e6, 1.2e5, 1.0e7)),
            (4.0e-3, (1.0e6, 5.3e5, 1.0e7)))
_PAPER_HALF_TRAVEL = 4.0e-3
# samples the estimate must stay within 10 um of the seat to count as landed
_LANDED_SAMPLES = 3
#: landing (equilibrium on the seat, not in Table II): diag(Q), chosen by
#: simulation on peterson2006 and hoffmann2003 with ``landing_offset`` 0.2 mm:
#: Q22 below about 2.5e5 hits the seat faster than 0.1 m/s (1.3 m/s with Table
#: II's 1 mm row), above about 5e5 the armature creeps for more than 10 ms
LANDING_Q = (1.0e6, 3.0e5, 1.0e7)


def table_ii_q(gap, half_travel=_PAPER_HALF_TRAVEL):
    """diag(Q) of Table II at ``gap`` (m) from the acting coil.

    The gap is scaled to the paper's l = 4 mm by ``half_travel``; Q22 is
    interpolated linearly in log between the table's rows and held beyond them.
    """
    g = gap * _PAPER_HALF_TRAVEL / half_travel
    gaps = [row[0] for row in TABLE_II]
    q22 = math.exp(float(np.interp(g, gaps, [math.log(row[1][1]) for row in TABLE_II])))
    return (TABLE_II[0][1][0], q22, TABLE_II[0][1][2])


def sontag_formula(a, b):
    """Sontag's universal formula (Sec. V-A) for ``a = L_f V``, ``b = L_g V`` (scalar input).

    ``u = -(a + sqrt(a^2 + b^4)) / b`` (0 for b = 0); for a < 0 the numerator is
    evaluated as ``b^4 / (sqrt(a^2 + b^4) - a)`` to avoid cancellation.
    """
    if b == 0.0:
        return 0.0
    b2 = b * b
    root = math.hypot(a, b2)
    num = a + root if a >= 0.0 else b2 * b2 / (root - a)
    return -num / b


def saturation_logic(v_fb, flux, supply, flux_floor=5.0e-3):
    """Eq. (19): voltage of the acting coil for feedback voltage ``v_fb``.

    Clipped to +/- ``supply`` (180 V in the paper); a negative voltage is only
    applied while the flux is at least ``flux_floor`` (5 mVs), so the coil
    lowers its flux but never builds a negative one.
    """
    if v_fb > 0.0:
        return min(v_fb, supply)
    if flux < flux_floor:
        return 0.0
    return max(v_fb, -supply)


def _mirror(s):
    s = list(s)
    s[0], s[1], s[2], s[3] = -s[0], -s[1], s[3], s[2]
    return s


class SontagController(EventController):
    """Seed 003 core: LQ-CLF with Sontag's feedback, observer and damped release.

    Parameters
    ----------
    model, sample_time, supply_voltage
        See :class:`emv_controller.base.EventController`.
    hover_lift : float or None
        Hover target as the distance (m) from the LOWER coil (Fig. 13: 1, 3,
        5, 6 mm); above ``y_seat`` the upper coil acts (mirrored design).
        None or 0: land on the lower seat.
    q : sequence of 3 floats, optional
        diag(Q) in (m, m/s, Vs) units, ``R = 1`` (Eq. (12)); default Table II
        interpolated at the target gap (:func:`table_ii_q`), for landing
        :data:`LANDING_Q`.
    landing_offset : float
        Landing: the set point lies this far (m) beyond the seat (the CLF's
        equilibrium is on the seat, the set point shifts it by ``N_x r``,
        ``N_u r``), so the armature meets the seat at about the slow closed-loop
        rate times this distance instead of creeping towards it.
    law : {'sontag', 'linear'}
        Sontag's formula, or its local approximation ``u = -2 B^T P x``
        (Eq. (14)), the comparison of Sec. VI.
    flux_floor : float
        Eq. (19) flux threshold (Vs), printed 5 mVs.
    release_voltage : float, optional
        Step 1 of Sec. V-B (V); default -30 V scaled by supply / 180 V.  Only
        applied while the releasing coil's flux is at least ``flux_floor``
        (below, it would build a negative, attracting flux).
    release_travel, brake_travel : float
        Travel (m) from the upper seat that ends step 1 (0.1 mm) and step 3
        (2 mm) of Sec. V-B.
    brake : bool
        Step 3 (full supply on the releasing coil) for hover targets below the
        mid-position; it also ends if the estimated velocity reverses first.
    flux_decay_gain : float
        Eq. (16) gain (1/s), printed 5e3.
    observer_poles : sequence of 2 complex, optional
        Eigenvalues of the observer error dynamics ``A_r - C_r [1 0]``
        (Sec. VII, ``place``); default a Butterworth pair at 4 sqrt(k_s/m)
        (3060 rad/s for peterson2006; the paper gives no gains), capped at
        0.5 / sample_time.
    reconstruct_flux : bool
        Always use Eq. (20) (flux from current and position), also when a flux
        reading is available; it is used anyway when the reading is NaN.

    Notes
    -----
    Phases: 'release' (step 1), 'preset' (step 3, hover below mid-position;
    the lower coil gets the feedforward ``u_pre[k]``, default 0 V),
    'feedback' (hovering stays here), 'landed' (landing only: the observer's
    position has stayed within 10 um of the seat for 3 samples; lower coil
    at :func:`~emv_controller.base.hold_voltage`).  The feedforward's ``y_r``
    replaces the set point from the switch on.

    ``signals``: ``y_hat``, ``v_hat`` (observer, wire frame), ``flux``,
    ``flux_other`` (acting / other coil, Vs), ``clf`` (V(x)), ``lfv``,
    ``lgv`` (Lie derivatives), ``u_fb`` (feedback voltage before Eq. (19)), ``y_r`` (set point).

    At exactly mid-position (``hover_lift = y_seat``) lambda_eq = 0: the
    linearisation has no input to the position and ``L_g V = 2 P_33 x_3``
    vanishes with the flux, so Sontag's u stays 0 and the armature swings
    freely (Fig. 4's free response); set point offsets are ignored there.

    Landing is this module's addition (the paper only hovers): with
    :data:`LANDING_Q` the closed loop at the seat has a slow real pole
    (about -160 rad/s), so the armature lands softly but in about 7 ms
    (peterson2006) instead of the 3.5-4 ms goal.
    """

    name = 'clf'
    reference = 'Peterson, Grizzle, Stefanopoulou, IEEE TCST 14(2), 2006, Secs. III, V-VII'

    def __init__(self, model, sample_time, supply_voltage, hover_lift=None, q=None,
                 landing_offset=0.2e-3, law='sontag', flux_floor=5.0e-3,
                 release_voltage=None, release_travel=0.1e-3, brake_travel=2.0e-3,
                 brake=True, flux_decay_gain=5.0e3, observer_poles=None,
                 reconstruct_flux=False):
        super().__init__(model, sample_time, supply_voltage)
        if law not in ('sontag', 'linear'):
            raise ValueError(f"law must be 'sontag' or 'linear', got {law!r}")
        ys = model.y_seat
        self.hover = bool(hover_lift)
        if self.hover and not 0.0 < hover_lift < 2.0 * ys:
            raise ValueError(f'hover_lift must be in (0, {2.0 * ys}) m, got {hover_lift}')
        #: equilibrium of the CLF and set point (m, wire frame)
        self.y_design = hover_lift - ys if self.hover else -ys
        self.y_target = self.y_design if self.hover else -ys - float(landing_offset)
        #: +1: the lower coil acts; -1: the upper coil (target above mid-position)
        self.sign = -1 if self.y_design > 0.0 else 1
        if self.sign < 0:
            self._check_symmetric()
        self.law = law
        self.flux_floor = float(flux_floor)
        self.release_voltage = (-30.0 / 180.0 * self.supply if release_voltage is None
                                else float(release_voltage))
        self.release_travel = float(release_travel)
        self.brake_travel = float(brake_travel)
        self.brake = bool(brake) and self.hover and self.y_design < 0.0
        self.flux_decay_gain = float(flux_decay_gain)
        self.reconstruct_flux = bool(reconstruct_flux)
        self.u_hold = hold_voltage(model)
        self._flux_states = model.state_names[2].startswith('phi')
        self._n = len(model.state_names)

        self._design_clf(q)
        self._design_observer(observer_poles)
        self.start()

    def _design_clf(self, q):
        """Eqs. (8)-(12): linearisation (acting coil's frame) and the LQ-CLF."""
        model, ys = self.model, self.model.y_seat
        lin = linearise_at_contact(model, self.sign * self.y_design)
        if abs(lin.u0) > self.supply:
            raise ValueError(f'{model.name}: holding y = {self.y_design} m needs '
                             f'{lin.u0:.0f} V, more than the {self.supply:.0f} V supply')
        self.lin = lin
        gap_eq = lin.y0 + ys
        # a current coil state (chung2007): the flux weight in current units
        dflux = 1.0
        if not self._flux_states:
            h = max(abs(lin.c0), 1e-3) * 1e-6
            dflux = (model.flux_from_current(lin.c0 + h, gap_eq)
                     - model.flux_from_current(lin.c0 - h, gap_eq)) / (2.0 * h)
        if q is None:
            q = table_ii_q(gap_eq, ys) if self.hover else LANDING_Q
        self.Q = np.diag([float(q[0]), float(q[1]), float(q[2]) * dflux * dflux])
        k, p, poles = control.lqr(lin.A, lin.B, self.Q, 1.0)
        self.K, self.P = np.asarray(k), np.asarray(p)
        self.lqr_poles = np.asarray(poles)
        self._p = float_rows(self.P)
        self._k2 = tuple(2.0 * float(x) for x in self.K.ravel())   # Eq. (14)
        self._g_const = self._flux_states and np.allclose(lin.B.ravel(), (0.0, 0.0, 1.0))
        # set point: the equilibrium shift (x, u) per metre, from [A B; C 0]; at
        # mid-position (no flux) the coil has no linear effect: no shift
        try:
            n = np.linalg.solve(np.block([[lin.A, lin.B], [lin.C, np.zeros((1, 1))]]),
                                np.array([0.0, 0.0, 0.0, 1.0]))
        except np.linalg.LinAlgError:
            n = np.zeros(4)
        self.N_x, self.N_u = tuple(float(v) for v in n[:3]), float(n[3])

    def _design_observer(self, observer_poles):
        """Sec. VII observer: e' = (A_r - C_r [1 0]) e (printed with +, a misprint)."""
        model, lin = self.model, self.lin
        # A_r: spring and damper only (the forces come from the measured coils)
        self.A_r = np.zeros((2, 2))
        for j, h in enumerate((1e-7, 1e-4)):
            sp = [lin.y0, 0.0] + [0.0] * (self._n - 2)
            sm = list(sp)
            sp[j] += h
            sm[j] -= h
            dp, dm = model.derivatives(sp, 0.0, 0.0, 0.0), model.derivatives(sm, 0.0, 0.0, 0.0)
            self.A_r[:, j] = [(dp[i] - dm[i]) / (2.0 * h) for i in range(2)]
        if observer_poles is None:
            w = min(4.0 * math.sqrt(-self.A_r[1, 0]), 0.5 / self.sample_time)
            observer_poles = (w * complex(-1.0, 1.0) / math.sqrt(2.0),
                              w * complex(-1.0, -1.0) / math.sqrt(2.0))
        self.observer_poles = np.asarray(observer_poles)
        gains = control.place(self.A_r.T, np.array([[1.0], [0.0]]), self.observer_poles).T
        self.g1, self.g2 = float(gains[0, 0]), float(gains[1, 0])
        # (z_hat - z_eq, v_hat)' = (A_r - C_r [1 0]) (.) + [0 1]^T a + C_r (z - z_eq),
        # a = magnetic acceleration (measured) + spring at z_eq; inputs linear
        # between samples (first-order hold), so the estimate at k uses sample k
        obs = control.ss(self.A_r - gains @ np.array([[1.0, 0.0]]),
                         np.hstack([np.array([[0.0], [1.0]]), gains]), np.eye(2), 0)
        obs = control.sample_system(obs, self.sample_time, method='foh')
        self._obs_abcd = tuple(float_rows(mat) for mat in (obs.A, obs.B, obs.C, obs.D))
        self._a0 = model.acceleration([lin.y0, 0.0] + [0.0] * (self._n - 2), 0.0, 0.0, 0.0)

    def _check_symmetric(self):
        m = self.model
        s = [0.3 * m.y_seat, 0.1, 0.0, 0.0] + [0.0] * (len(m.state_names) - 4)
        s[2] = m.coil_state(1.0, m.gaps(s[0])[0])
        s[3] = m.coil_state(2.0, m.gaps(s[0])[1])
        d = m.derivatives(s, 3.0, 5.0, 0.0)
        dm = m.derivatives(_mirror(s), 5.0, 3.0, 0.0)
        if not np.allclose(_mirror(d)[:4], dm[:4], rtol=1e-9, atol=1e-12):
            raise ValueError(f'{m.name}: hovering above mid-position mirrors the model, '
                             'which is not symmetric')

    def start(self, feedforward=None):
        """Reset phase, observer and release sequence for an event released at k = 0."""
        super().start(feedforward)
        self._z = None             # observer state (acting frame)
        self._near = 0             # samples the estimate has been on the seat
        self._decay = False        # Eq. (16) active on the releasing coil

    # -- helpers -----------------------------------------------------------------

    def _coil(self, i, phi, gap):
        """Coil state and flux from the readings (Eq. (20) when phi is NaN)."""
        m = self.model
        gap = min(max(gap, 0.0), 2.0 * m.y_seat)
        if self.reconstruct_flux or not math.isfinite(phi):
            return m.coil_state(i, gap), m.flux_from_current(i, gap)
        return (phi if self._flux_states else m.coil_state(i, gap)), phi

    def _observe(self, y, st):
        """Sec. VII observer, one step: estimate ``(y_hat, v_hat)`` at this sample
        (acting frame) from the measured position ``y`` and the magnetic force of
        the measured coil states in ``st`` (spring and damper act on the estimate)."""
        m, y0 = self.model, self.lin.y0
        mech = [0.0] * self._n
        mech[0] = y
        w = (m.acceleration(st, 0.0, 0.0, 0.0) - m.acceleration(mech, 0.0, 0.0, 0.0)
             + self._a0, y - y0)
        a, b, c, d = self._obs_abcd
        if self._z is None:      # start at rest at the measured position: x = C z + D w
            x = (y - y0, 0.0)
            r = [x[i] - d[i][0] * w[0] - d[i][1] * w[1] for i in range(2)]
            det = c[0][0] * c[1][1] - c[0][1] * c[1][0]
            self._z = ((c[1][1] * r[0] - c[0][1] * r[1]) / det,
                       (c[0][0] * r[1] - c[1][0] * r[0]) / det)
        z = self._z
        est = [c[i][0] * z[0] + c[i][1] * z[1] + d[i][0] * w[0] + d[i][1] * w[1]
               for i in range(2)]
        self._z = tuple(a[i][0] * z[0] + a[i][1] * z[1] + b[i][0] * w[0] + b[i][1] * w[1]
                        for i in range(2))
        return y0 + est[0], est[1]

    def _preset(self, k):
        ff = self.feedforward
        if ff is not None and len(ff.u_pre):
            return float(ff.u_pre[min(k, len(ff.u_pre) - 1)])
        return 0.0

    def set_point(self, j):
        """Position set point (m, wire frame) ``j`` samples after the switch."""
        ff = self.feedforward
        if ff is not None and len(ff.y_r):
            return float(ff.y_r[min(j, len(ff.y_r) - 1)])
        return self.y_target

    def feedback_voltage(self, x, f, g):
        """Voltage deviation of the law for the error state ``x``, drift ``f``
        and input vector ``g`` (acting frame); also ``L_f V``, ``L_g V``, ``V(x)``."""
        p = self._p
        px = [p[i][0] * x[0] + p[i][1] * x[1] + p[i][2] * x[2] for i in range(3)]
        a = 2.0 * (px[0] * f[0] + px[1] * f[1] + px[2] * f[2])
        b = 2.0 * (px[0] * g[0] + px[1] * g[1] + px[2] * g[2])
        v = px[0] * x[0] + px[1] * x[1] + px[2] * x[2]
        if self.law == 'linear':
            k2 = self._k2
            return -(k2[0] * x[0] + k2[1] * x[1] + k2[2] * x[2]), a, b, v
        return sontag_formula(a, b), a, b, v

    # -- one sample ----------------------------------------------------------------

    def update(self, s):
        """One sample: release sequence or CLF feedback, observer; ``(u_l, u_u)``."""
        m, lin, sg = self.model, self.lin, self.sign
        ys = m.y_seat
        # acting frame: the acting coil (a) is the 'lower' one, o the other
        if sg > 0:
            y, i_a, i_o, p_a, p_o = s.y, s.i_l, s.i_u, s.phi_l, s.phi_u
        else:
            y, i_a, i_o, p_a, p_o = -s.y, s.i_u, s.i_l, s.phi_u, s.phi_l
        c_a, lam_a = self._coil(i_a, p_a, ys + y)
        c_o, lam_o = self._coil(i_o, p_o, ys - y)
        st = [0.0] * self._n
        st[0], st[2], st[3] = y, c_a, c_o
        y_hat, v_hat = self._observe(y, st)
        st[1] = v_hat

        # -- phases (travel from the upper seat, wire frame)
        travel = ys - s.y
        v_wire = sg * v_hat
        if self.phase == 'release' and travel >= self.release_travel:
            self.phase = 'preset' if self.brake else 'feedback'
        if self.phase == 'preset' and (travel >= self.brake_travel or v_wire >= 0.0):
            self.phase = 'feedback'
        if self.phase == 'feedback':
            if self.switch_index is None:
                self.switch_index = s.k
                self.y_fb, self.v_fb = s.y, v_wire
            if not self.hover:
                self._near = self._near + 1 if landed(y_hat, ys) else 0
                if self._near >= _LANDED_SAMPLES:
                    self.phase = 'landed'

        lam_rel = lam_o if sg > 0 else lam_a     # releasing (upper) coil
        y_r = lfv = lgv = u_fb = clf = math.nan
        if self.phase == 'feedback':
            y_r = self.set_point(s.k - self.switch_index)
            r = sg * (y_r - self.y_design)
            nx = self.N_x
            x = (y - lin.y0 - nx[0] * r, v_hat - nx[1] * r, c_a - lin.c0 - nx[2] * r)
            u0 = lin.u0 + self.N_u * r
            f = m.derivatives(st, u0, 0.0, 0.0)   # f(x) of Eq. (2), both coils
            if self._g_const:
                g = (0.0, 0.0, 1.0)
            else:
                f1 = m.derivatives(st, u0 + 1.0, 0.0, 0.0)
                g = (f1[0] - f[0], f1[1] - f[1], f1[2] - f[2])
            du, lfv, lgv, clf = self.feedback_voltage(x, f, g)
            u_fb = u0 + du
            u_a = saturation_logic(u_fb, lam_a, self.supply, self.flux_floor)
            # Eq. (16) on the other coil (the releasing one): once the hovering
            # armature turned, at once when landing (it needs the spring's energy)
            self._decay = self._decay or sg < 0 or v_wire >= 0.0 or not self.hover
            u_o = -self.flux_decay_gain * lam_o if self._decay else 0.0
            u_l, u_u = (u_a, u_o) if sg > 0 else (u_o, u_a)
        elif self.phase == 'landed':
            u_l, u_u = self.u_hold, -self.flux_decay_gain * lam_rel
        else:
            if self.phase == 'release':
                u_u = self.release_voltage if lam_rel >= self.flux_floor else 0.0
            else:
                u_u = self.supply
            u_l = self._preset(s.k)

        self.signals = {'y_hat': sg * y_hat, 'v_hat': v_wire, 'flux': lam_a,
                        'flux_other': lam_o, 'clf': clf, 'lfv': lfv, 'lgv': lgv,
                        'u_fb': u_fb, 'y_r': y_r}
        return self.clip(u_l), self.clip(u_u)

    def closed_loop(self):
        """Discrete local closed loop (dt = sample_time) from the set point offset
        ``r = y_r - y_design`` (m) to ``y - y_design`` (m).

        ``r`` moves the CLF's equilibrium by ``N_x r`` with the voltage
        ``N_u r`` (unit DC gain); locally Sontag's feedback is taken as
        ``-2 B^T P x`` (Eq. (14)).  The plant is the linearisation at
        ``y_design`` under a zero-order hold; the observer's error dynamics are
        not excited by ``r`` and are left out.  For landing ``y_design`` is the
        seat and the own set point is ``r = -landing_offset``.
        """
        lin = self.lin
        plant = control.sample_system(control.ss(lin.A, lin.B, lin.C, 0), self.sample_time,
                                      method='zoh')
        k2 = 2.0 * self.K
        ad, bd = np.asarray(plant.A), np.asarray(plant.B)
        b = bd * ((k2 @ np.array(self.N_x)).item() + self.N_u)
        return control.ss(ad - bd @ k2, b, lin.C, 0, self.sample_time)
