"""The pulse handling of the authors' published code, emulated, to reproduce its numbers.

The paper's pulse (Eqs. 6-7; :func:`~vertexpulse.physics.activity.pulse_shape`) is a rate
``f(t) = C1 X0 s(t)`` that is zero outside ``[t0, t0 + dT]``. The authors' code (public
repository FernandaPerezV/Annual-Killifish-Interface, file ``classes_and_functions.py``:
function ``c_t_nuevo_gral`` makes the samples, method ``Cell.P_vertex`` picks one per step,
``Cell.v_P0_nuevas``/``v_A0_nuevas`` add it to the rate of ``P0``/``A0``; the loop in
``MainFile.py`` calls ``pulso_vertex(k)`` then ``evol_vertex(k dt)`` for k = 1..N) differs in two
ways, which this module reproduces (and nothing else of that code):

1. **Sampling on the step grid.** With ``d1 = (t0 + phi dT) - t0`` and ``d2 = dT + t0 - (t0 +
   phi dT)`` (in floating point, as there), the samples are

   .. math::

       c_j = -C_1 \\sin(\\pi\\, j\\,dt / d_1),\\quad j = 0..n_1-1,\\qquad
       c_{n_1+j} = C_1 (d_1/d_2) \\sin(\\pi\\, j\\,dt / d_2),\\quad j = 0..n_2-1,

   with ``n_i = len(np.arange(0, d_i, dt))``, i.e. ``ceil(d_i / dt)`` in floating point: one
   sample more than ``d_i / dt`` when the quotient rounds up (0.8 / 0.01 = 80.00000000000001
   gives 81), which shifts the second half by one step. They are placed after
   ``m = int(t0 / dt)`` zeros (computed as ``int((1 / (d dt)) t0 d)`` with ``d = frame_dt / dt``),
   giving the sequence ``c3``.
2. **Hold after the pulse.** The rate used on step ``k`` (from ``(k-1) dt`` to ``k dt``) is
   ``H_k = c3[k]`` while ``t0 / dt <= k <= (t0 + dT) / dt`` and ``H_k = H_{k-1}`` otherwise
   (``H_0 = 0``): the value is never reset, so the last sample of the window stays on for the
   rest of the run. That last sample is ``c3[K]`` with ``K = floor((t0 + dT) / dt)``, the
   second-half sample ``j* = K - m - n1``. Without an extra sample the window ends on the zero
   padding (``j* = n2``, no hold); with one in the second half only, ``j* dt = d2`` and the
   hold is ``sin(pi)`` ~ 1e-15; with one in the first half (the second half shifted by a
   step), ``j* dt = d2 - dt`` and

   .. math::

       H_\\infty = C_1 (d_1 / d_2) \\sin(\\pi\\, dt / d_2)
                 \\approx C_1 \\pi\\, dt\\, d_1 / d_2^2
                 \\ (= C_1 \\pi dt / d_2 \\text{ at } \\phi = 1/2),

   so ``X0`` grows by ``H_inf X0(0)`` per hour after the pulse (``nu = 0``): P0 of cell 32 of the
   killifish data (``C1 = 0.43``, ``dT = 1.2`` h) by 17.6 % by 11 h.

The emulated rate is right-continuous and piecewise constant on the grid: ``f(t) = H_k X0(0)``
for ``(k-1) dt <= t < k dt``, so explicit Euler at step ``dt`` on the same grid (which evaluates
the right-hand side at ``(k-1) dt`` for the step to ``k dt``) uses exactly the authors' ``H_k``.
The authors' code also advances ``A0``/``P0`` before the positions within a step (the positions'
step sees the new references: ``Tissue.evol_vertex`` runs ``A0_P0_nuevas_vertex()`` before
``pos_nuevas_vertex()``). That is the integrator, not the pulse: it is Euler's
``euler_order = "references-first"`` (:class:`~vertexpulse.solve.solvers.EulerSolver`), which
:func:`~vertexpulse.tracking.replay_options` selects for ``pulse_handling = "authors-code"`` with
``method = "euler"``. With both, Euler at ``dt = 0.01`` gives E1/E2 within +0.08 % / +0.05 % of
what their code prints (``studies/killifish/tables_authors_code.md``). What is left is their
code's other departures from our model, not emulated here: it moves the vertices with the
unconstrained 3-D force and then projects them on the sphere (``pos_nuevas_vertex`` then
``colaps``), where our Euler steps with the tangential (constrained) force and projects; its area
force ``-K_A/2 (A - A0) k x (r_next - r_prev)`` (``Vertex.v_nuevas``) leaves out the derivative
of the centroid normal ``k``; its ``A0(0)`` is the data file's frame-1 area
(``APinicial_m_3.txt``, an unprojected fan, up to 0.28 % above the model's projected one), and
its ``E2`` divides by ``P̄ = 334.5`` µm (``MainFile.py``), ours by the frame-1 mean 334.5106.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import ReplayError, check_choice
from vertexpulse.model.model import VertexModel
from vertexpulse.tracking.replay import PulseHandling, register_pulse_handling

__all__ = ["PULSE_HANDLINGS", "AUTHORS_CODE", "AuthorsPulses", "AuthorsPulseModel",
           "authors_pulse_samples",
           "authors_pulse_rates"]

#: How a replay turns a pulse table into rates: the paper's equations (``pulse_shape``, zero
#: outside the pulse) or the authors' published code (sampled on its step grid, last sample held).
PULSE_HANDLINGS = ("paper", "authors-code")


def authors_pulse_samples(t0: float, duration: float, amplitude: float, fraction: float = 0.5,
                          *, dt: float = 0.01, frame_dt: float = 0.2) -> np.ndarray:
    """The sequence ``c3`` of the authors' code without its trailing zeros (module docstring,
    item 1): ``m`` zeros then the ``n1 + n2`` samples of the two half-cycles.

    Parameters
    ----------
    t0, duration, amplitude, fraction : float
        The pulse: start [h], ``dT`` [h], ``C1`` [1/h] and contracting fraction ``phi``.
    dt : float
        The authors' step [h] (0.01 in ``MainFile.py``).
    frame_dt : float
        Their frame interval [h] (0.2), which enters the offset ``m`` through round-off only.

    Returns
    -------
    ndarray of shape (m + n1 + n2,)
        Relative rates [1/h]; index ``k`` is the value for step ``k``.
    """
    tm = t0 + duration * fraction
    d1 = tm - t0
    d2 = duration + t0 - tm
    first = -amplitude * np.sin((np.pi / d1) * np.arange(0.0, d1, dt))
    second = amplitude * (d1 / d2) * np.sin((np.pi / d2) * np.arange(0.0, d2, dt))
    steps_per_frame = frame_dt / dt
    m = int((1.0 / (steps_per_frame * dt)) * t0 * steps_per_frame)
    return np.concatenate([np.zeros(m), first, second])


def authors_pulse_rates(t0: float, duration: float, amplitude: float, fraction: float = 0.5, *,
                        n_steps: int, dt: float = 0.01, frame_dt: float = 0.2) -> np.ndarray:
    """The relative rate ``H_k`` the authors' code uses on each step (module docstring, item 2).

    Parameters
    ----------
    t0, duration, amplitude, fraction, dt, frame_dt
        As :func:`authors_pulse_samples`.
    n_steps : int
        Number of steps ``N`` (``t_final / dt``).

    Returns
    -------
    ndarray of shape (n_steps + 1,)
        ``H_0 = 0``, ``H_k`` for the step from ``(k-1) dt`` to ``k dt`` [1/h]: the sample
        ``c3[k]`` inside the window ``t0/dt <= k <= (t0 + dT)/dt``, the last one held after it.
    """
    c3 = authors_pulse_samples(t0, duration, amplitude, fraction, dt=dt, frame_dt=frame_dt)
    k = np.arange(n_steps + 1)
    inside = (k >= t0 / dt) & (k <= (t0 + duration) / dt) & (k >= 1)
    sampled = np.where(inside, np.concatenate([c3, np.zeros(max(0, n_steps + 1 - len(c3)))])
                       [:n_steps + 1], 0.0)
    # hold: the value of the last step inside the window so far (0 before the first)
    last = np.maximum.accumulate(np.where(inside, k, 0))
    return sampled[last]


@dataclass(frozen=True, eq=False)
class AuthorsPulses:
    """The pulses of a model as the authors' code applies them: per-step relative rates.

    Attributes
    ----------
    cells : dict of {"A", "P"} to ndarray of int, shape (n_q,)
        Model cells with a pulse on that quantity (at most one each, as in the authors' code).
    rates : dict of {"A", "P"} to ndarray, shape (n_q, N + 1)
        ``H_k`` of each (:func:`authors_pulse_rates`).
    dt : float
        The step grid [h], from ``t_origin``.
    t_origin : float
        Time [h] of step 0 (the replay's first frame).
    """

    cells: dict
    rates: dict
    dt: float
    t_origin: float = 0.0

    @classmethod
    def from_pulses(cls, pulses, t_final: float, *, dt: float = 0.01, frame_dt: float = 0.2,
                    t_origin: float = 0.0) -> "AuthorsPulses":
        """Emulate ``pulses`` (:class:`~vertexpulse.physics.activity.Pulse`, model cell ids) on
        the grid ``t_origin + k dt`` up to ``t_final``.

        Raises
        ------
        ReplayError
            A bad ``dt``, or two pulses of one quantity on one cell (the authors' code holds one
            pulse per cell and quantity: a second row overwrites the first).
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ReplayError(f"authors-code pulse step dt must be > 0, got {dt}")
        n_steps = max(1, math.ceil((t_final - t_origin) / dt - 1e-9))
        cells, rates = {}, {}
        for q in "AP":
            ps = [p for p in pulses if p.quantity == q]
            c = np.array([p.cell for p in ps], dtype=np.int64)
            if len(np.unique(c)) < len(c):
                raise ReplayError(f"pulse_handling='authors-code' takes at most one {q} pulse "
                                  "per cell (the authors' code keeps one per cell)")
            cells[q] = c
            rates[q] = np.array([authors_pulse_rates(p.t0 - t_origin, p.duration, p.amplitude,
                                                     p.fraction, n_steps=n_steps, dt=dt,
                                                     frame_dt=frame_dt) for p in ps]
                                ).reshape(len(ps), n_steps + 1)
        return cls(cells, rates, float(dt), float(t_origin))

    def step_index(self, t: float) -> int:
        """The step ``k`` whose rate holds at ``t``: ``(k-1) dt <= t - t_origin < k dt`` (to
        1e-7 of a step, so that Euler's ``t0 + j h`` on the grid lands on its own step)."""
        return int(math.floor((t - self.t_origin) / self.dt + 1e-7)) + 1

    def rate(self, t: float, q: str, n_cells: int) -> np.ndarray:
        """Relative rate ``H_k(t)`` [1/h] of every cell for quantity ``q``, shape (n_cells,)
        (the last step's value after the grid's end, zero before its start)."""
        out = np.zeros(n_cells)
        c = self.cells[q]
        if len(c):
            k = self.step_index(t)
            if k >= 1:
                r = self.rates[q]
                out[c] = r[:, min(k, r.shape[1] - 1)]
        return out


class AuthorsPulseModel(VertexModel):
    """A :class:`~vertexpulse.model.VertexModel` whose pulse rates are the authors' code's
    (module docstring): ``f_q(t) = H_k(t) X0(0)`` per cell instead of ``C1 X0(0) s(t)``.
    Everything else (energy, plasticity, expansion, constraint, Jacobian: the pulse rate does
    not depend on the state) is the base model's.

    Parameters
    ----------
    *args, **kwargs
        Those of :class:`~vertexpulse.model.VertexModel`.
    authors_pulses : AuthorsPulses
        In the model's cell ids.
    """

    def __init__(self, *args, authors_pulses: AuthorsPulses, **kwargs):
        self.authors_pulses = authors_pulses
        super().__init__(*args, **kwargs)

    def _pulse_rates(self, t, q, x0):
        return self.authors_pulses.rate(t, q, self.topology.n_cells) * x0

    def with_tissue(self, tissue):
        """The same model on another topology (after a T1), with the same emulated pulses."""
        base = super().with_tissue(tissue)
        return AuthorsPulseModel(tissue, base.energy, base.protocol, base.motion, base.A0_init,
                                 base.P0_init, cell_ids=base.cell_ids,
                                 vertex_ids=base.vertex_ids, mean_edge=base.mean_edge_length(),
                                 authors_pulses=self.authors_pulses)


def check_pulse_handling(value: str) -> str:
    """``value`` if it is one of :data:`PULSE_HANDLINGS`, else a ReplayError naming them."""
    check_choice("pulse_handling", value, PULSE_HANDLINGS, ReplayError)
    return value


def _authors_model(tissue, energy, protocol, motion, *, pulses, t_final, t_origin, frame_dt,
                   options, **model_kw) -> AuthorsPulseModel:
    """The replay's model with the authors' pulses (:class:`PulseHandling` ``build``)."""
    unknown = sorted(set(options) - {"authors_dt"})
    if unknown:
        raise ReplayError(f"pulse_handling 'authors-code' takes the option authors_dt only, got "
                          f"{unknown}")
    emulated = AuthorsPulses.from_pulses(pulses, float(t_final),
                                         dt=float(options.get("authors_dt", 0.01)),
                                         frame_dt=frame_dt, t_origin=t_origin)
    return AuthorsPulseModel(tissue, energy, protocol, motion, authors_pulses=emulated,
                             **model_kw)


#: The authors' code's pulse handling, registered with the replay by name: its pulses, its Euler
#: order of updates; forward sensitivities do not follow its held samples.
AUTHORS_CODE = register_pulse_handling(PulseHandling(
    "authors-code", _authors_model, euler_order="references-first", exact_sensitivities=False))
