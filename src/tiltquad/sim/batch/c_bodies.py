"""Lane-loop bodies of the batched closed loop's C (:mod:`tiltquad.sim.batch.c_loop` fills its
template with them): the RK4 stages, the divergence checks, the actuator rates, the controller
update and the per-sample metrics. Pure functions of their arguments, printed as text.
"""

from __future__ import annotations

from ...compiled.c_source import lane_copy

NY = 20        # body states + actuator states (quasi-static fidelity)
NY_FULL = 24   # ... + the tilt rates of the second-order servo (fidelity "full")
NACT = 10      # per-vehicle actuator values, in c_loop.ACT order

_ST = {"diverged": 1, "singular": 2, "ground": 3}


def _lane_loop(body: list[str]) -> str:
    return ("            #pragma GCC ivdep\n            for (int j = 0; j < TQ_BLOCK; j++) {\n"
            + "\n".join(body) + "\n            }")


def step_loops(realistic: bool, full: bool = False) -> str:
    """One RK4 step as four lane loops, one per stage (the exact operation order of
    :func:`tiltquad.sim.integrators.rk4_step`), then the divergence / singularity / ground checks.

    Stage s reads its state ``yt`` from the block array YT (Y for the first), evaluates the
    right-hand side with the wind of its time (w0 at t, w1 at t + h/2, w2 at t + h), and writes
    the next stage's state and the running sum ``((k1 + 2 k2) + 2 k3)`` (ACC). Measured as fast as
    the whole step in one loop (which spills heavily), with loops a quarter of the size.
    """
    ny = NY_FULL if full else (NY if realistic else 12)
    I = " " * 16
    if full:
        call = "tqb_f_full(yt, c, pj, aj, w, kd);"
        extra = [f"{I}double c[8], aj[TQB_NACT];", lane_copy("c", "C", 8, I), lane_copy("aj", "ACT", NACT, I)]
    elif realistic:
        call = "tqb_f_real(yt, c, pj, aj, w, kd);"
        extra = [f"{I}double c[8], aj[TQB_NACT];", lane_copy("c", "C", 8, I), lane_copy("aj", "ACT", NACT, I)]
    else:
        call = "tq_rhs_core(yt, cj, pj, w, kd);"
        extra = [f"{I}double cj[TQ_NC];", _nc_copy("cj[{k}] = CP[{k} * TQ_BLOCK + j];", I)]
    loops = []
    # stage: (wind row in the step's table: 0 at t, 1 at t + h/2, 2 at t + h; step to the next
    # stage's state; where this stage's state is)
    for s, (wrow, h, src) in enumerate(((0, "hh", "Y"), (1, "hh", "YT"), (1, "h", "YT"), (2, None, "YT"))):
        body = [f"{I}double yt[{ny}], kd[{ny}], pj[TQ_NP], w[3];", lane_copy("yt", src, ny, I), lane_copy("pj", "PRM", 12, I)]
        body += extra
        body += [f"{I}w[{c}] = WC[{c} * TQ_BLOCK + j] + wt[{3 * wrow + c}];" for c in range(3)]
        body.append(I + call)
        if s < 3:
            body += [f"{I}YT[{i} * TQ_BLOCK + j] = Y[{i} * TQ_BLOCK + j] + {h} * kd[{i}];" for i in range(ny)]
        if s == 0:
            body += [f"{I}ACC[{i} * TQ_BLOCK + j] = kd[{i}];" for i in range(ny)]
        elif s < 3:
            body += [f"{I}ACC[{i} * TQ_BLOCK + j] = ACC[{i} * TQ_BLOCK + j] + 2.0 * kd[{i}];" for i in range(ny)]
        else:
            body += [f"{I}double y[{ny}], yn[{ny}];", lane_copy("y", "Y", ny, I)]
            body += [f"{I}yn[{i}] = y[{i}] + h6 * (ACC[{i} * TQ_BLOCK + j] + kd[{i}]);" for i in range(ny)]
            body += _checks(ny, I)
        loops.append(_lane_loop(body))
    return "\n".join(loops)


def _checks(ny: int, I: str) -> list[str]:
    """Keep the step (finite, within DIVERGENCE_BOUND), count saturation, then singular / ground."""
    ok = " & ".join(f"(fabs(yn[{i}]) <= TQB_BOUND)" for i in range(ny))
    body = [
        f"{I}const long run = RUN[j] != 0.0;",
        f"{I}const long ok = {ok};",
        f"{I}const long keep = run & ok;",
    ]
    body += [f"{I}Y[{i} * TQ_BLOCK + j] = keep ? yn[{i}] : y[{i}];" for i in range(ny)]
    body += [f"{I}SAT[{i} * TQ_BLOCK + j] += keep ? CL[{i} * TQ_BLOCK + j] : 0.0;" for i in range(8)]
    body += [
        f"{I}const long div = run & !ok;",
        f"{I}const long sing = keep & (fabs(tq_cos(yn[4])) < TQB_COS_MIN);",
        f"{I}const long gnd = keep & !sing & ground & (yn[11] < 0.0);",
        f"{I}const long stop = div | sing | gnd;",
        f"{I}ST[j] = div ? {_ST['diverged']}.0 : (sing ? {_ST['singular']}.0 : (gnd ? {_ST['ground']}.0 : ST[j]));",
        f"{I}EV[j] = stop ? (double)(k + 1) : EV[j];",
        f"{I}RUN[j] = stop ? 0.0 : RUN[j];",
        f"{I}FIN[j] = (sing | gnd) ? 1.0 : FIN[j];",
    ]
    return body


#: Upper bound of the model kernel's ``TQ_NC`` (17 today) for the guarded copies below.
_NC_MAX = 64


def _nc_copy(stmt: str, indent: str) -> str:
    """``stmt`` for k < TQ_NC, one statement each, guarded by the preprocessor: the source needs
    no SymPy (its text is part of the cache key, computed on every start) and gcc sees straight-line
    code (it does not unroll a 17-iteration inner loop before vectorising the lane loop)."""
    out = []
    for k in range(_NC_MAX):
        out += [f"#if TQ_NC > {k}", indent + stmt.format(k=k), "#endif"]
    out.append(f"#if TQ_NC > {_NC_MAX}\n#error \"TQ_NC exceeds tiltquad.sim.batch.c_loop._NC_MAX\"\n#endif")
    return "\n".join(out)


def pre_loop() -> str:
    """Ideal actuators: the input-only part of the model, once per controller update."""
    I = " " * 12
    return ("        #pragma GCC ivdep\n        for (int j = 0; j < TQ_BLOCK; j++) {\n"
            f"{I}double cj[TQ_NC], uj[8], pj[TQ_NP];\n" + lane_copy("uj", "C", 8, I) + "\n" + lane_copy("pj", "PRM", 12, I)
            + f"\n{I}tq_rhs_pre(uj, pj, cj);\n"
            + _nc_copy("CP[{k} * TQ_BLOCK + j] = cj[{k}];", I)
            + "\n        }")



_SPIN = (1.0, -1.0, 1.0, -1.0)


def rates() -> str:
    I = " " * 4
    out = []
    for i in range(4):
        out.append(f"{I}yd[{12 + i}] = (c[{i}] - y[{12 + i}]) * (fabs(c[{i}]) > fabs(y[{12 + i}]) ? iup : idown);")
    for i in range(4, 8):
        out.append(f"{I}{{ const double d = (c[{i}] - y[{12 + i}]) * its; "
                   f"yd[{12 + i}] = d < -rmax ? -rmax : (d > rmax ? rmax : d); }}")
    return "\n".join(out)


def rates_full() -> str:
    """Rotor rates as :func:`rates`, then the second-order servo (Actuators.rates): r[0..11]."""
    I = " " * 4
    out = [f"{I}r[{i}] = (c[{i}] - y[{12 + i}]) * (fabs(c[{i}]) > fabs(y[{12 + i}]) ? iup : idown);" for i in range(4)]
    out += [f"{I}r[{4 + i}] = y[{20 + i}];" for i in range(4)]
    for i in range(4):
        out.append(f"{I}{{ double d = skp * (c[{4 + i}] - y[{16 + i}]); d = d < -rmax ? -rmax : (d > rmax ? rmax : d); "
                   f"r[{8 + i}] = s2zw * (d - y[{20 + i}]); }}")
    return "\n".join(out)


def update() -> str:
    """Lane body of the update: finite check, saturation (actuators.saturate_command), faults, commit."""
    I = " " * 16
    out = [
        f"{I}const long run = RUN[j] != 0.0;",
        f"{I}const double wmax = ACT[A_WMAX * B + j], amax = ACT[A_AMAX * B + j];",
        f"{I}const long sat = ACT[A_SAT * B + j] != 0.0;",
        f"{I}double u[8], c[8];",
        lane_copy("u", "UN", 8, I),
    ]
    ok = " & ".join(f"(fabs(u[{i}]) <= TQB_BIG)" for i in range(8))
    for i in range(4):
        s = _SPIN[i]
        out.append(f"{I}{{ const double sw = {s!r} * u[{i}]; "
                   f"const double v = sw < 0.0 ? 0.0 : (sw > wmax ? {s!r} * wmax : u[{i}]); c[{i}] = sat ? v : u[{i}]; }}")
    for i in range(4, 8):
        out.append(f"{I}{{ const double v = u[{i}] < -amax ? -amax : (u[{i}] > amax ? amax : u[{i}]); "
                   f"c[{i}] = sat ? v : u[{i}]; }}")
    out += [
        f"{I}const long bad = !({ok} & (OKZ[j] != 0.0));",
        f"{I}const double kk = (double)k;",
        f"{I}double cf[8];",
    ]
    # faults (sim.faults.apply_faults) on the saturated command: a failed rotor's speed 0 from its
    # step FS on (+inf: none); a stuck servo its actual tilt (ideal actuators: this command) at its step
    for i in range(4):
        out.append(f"{I}cf[{i}] = kk >= FS[{i} * B + j] ? 0.0 : c[{i}];")
    for i in range(4, 8):
        out.append(f"{I}{{ const double fs = FS[{i} * B + j], src = real ? Y[{12 + i} * B + j] : c[{i}]; "
                   f"FV[{i - 4} * B + j] = (run & (kk == fs)) ? src : FV[{i - 4} * B + j]; "
                   f"cf[{i}] = kk >= fs ? FV[{i - 4} * B + j] : c[{i}]; }}")
    for i in range(8):
        out.append(f"{I}UC[{i} * B + j] = run ? u[{i}] : UC[{i} * B + j];")
        out.append(f"{I}C[{i} * B + j] = run ? cf[{i}] : C[{i} * B + j];")
        out.append(f"{I}CL[{i} * B + j] = run ? (c[{i}] != u[{i}] ? 1.0 : 0.0) : CL[{i} * B + j];")
    out += [
        f"{I}const long div = run & bad;",
        f"{I}COMMIT[j] = (run & !bad) ? 1.0 : 0.0;",
        f"{I}ST[j] = div ? {_ST['diverged']}.0 : ST[j];",
        f"{I}EV[j] = div ? (double)k : EV[j];",
        f"{I}FIN[j] = div ? 1.0 : FIN[j];",
        f"{I}RUN[j] = div ? 0.0 : RUN[j];",
    ]
    return "\n".join(out)


def sample() -> str:
    """Lane body of the per-sample reductions (sim.scenarios.metrics, reduced on the fly)."""
    I = " " * 16
    out = [
        f"{I}const long on = (RUN[j] != 0.0) | (FIN[j] != 0.0);",
        f"{I}const double dx = Y[9 * B + j] - REF[9 * B + j], dy = Y[10 * B + j] - REF[10 * B + j],"
        f" dz = Y[11 * B + j] - REF[11 * B + j];",
        f"{I}const double pe = sqrt(dx * dx + dy * dy + dz * dz);",
        f"{I}MPE[j] = on ? tqb_max(MPE[j], pe) : MPE[j];",
        # the samples tq.simulate records with record_every = M (controller updates and the last)
        f"{I}SQ[j] = (on & csamp) ? SQ[j] + pe * pe : SQ[j];",
        f"{I}NSQ[j] = (on & csamp) ? NSQ[j] + 1.0 : NSQ[j];",
        f"{I}MZN[j] = on ? tqb_max(MZN[j], -Y[11 * B + j]) : MZN[j];",
        f"{I}const long snap = on & ((double)k == SNAPK[j]);",
    ] + [f"{I}SN[{i} * B + j] = snap ? Y[{i} * B + j] : SN[{i} * B + j];" for i in range(12)] + [
        f"{I}LOUT[j] = (on & (pe >= band)) ? (double)k : LOUT[j];",
        f"{I}MPHI[j] = on ? tqb_max(MPHI[j], fabs(Y[3 * B + j])) : MPHI[j];",
        f"{I}MTH[j] = on ? tqb_max(MTH[j], fabs(Y[4 * B + j])) : MTH[j];",
        f"{I}double ua[8];",
    ]
    out += [f"{I}ua[{i}] = real ? Y[{12 + i} * B + j] : C[{i} * B + j];" for i in range(8)]
    out += [f"{I}MAL[{i} * B + j] = on ? tqb_max(MAL[{i} * B + j], fabs(ua[{4 + i}])) : MAL[{i} * B + j];"
            for i in range(4)]
    out.append(f"{I}const double kp = PRM[3 * B + j];")
    out += [f"{I}const double T{i} = kp * (ua[{i}] * ua[{i}]);" for i in range(4)]
    out += [
        f"{I}const double s = (((T0 + TPREV[0 * B + j]) + (T1 + TPREV[1 * B + j])) + (T2 + TPREV[2 * B + j]))"
        f" + (T3 + TPREV[3 * B + j]);",
        f"{I}const double term = 0.5 * s * dtk;",
        # Neumaier's compensated sum: the trapezoid over 1e4+ samples stays exact to ~1 ulp.
        f"{I}const double e0 = EFF[j], e1 = e0 + term;",
        f"{I}const double err = fabs(e0) >= fabs(term) ? (e0 - e1) + term : (term - e1) + e0;",
        f"{I}const long add = on & (k > 0);",
        f"{I}EFF[j] = add ? e1 : EFF[j];",
        f"{I}EFFC[j] = add ? EFFC[j] + err : EFFC[j];",
    ]
    out += [f"{I}TPREV[{i} * B + j] = on ? T{i} : TPREV[{i} * B + j];" for i in range(4)]
    out += [
        f"{I}const double ox = os_ref ? REF[9 * B + j] : os0, oy = os_ref ? REF[10 * B + j] : os1,"
        f" oz = os_ref ? REF[11 * B + j] : os2;",
        f"{I}const double sg = os_ref ? -1.0 : 1.0;",
        f"{I}const double ov = sg * (((Y[9 * B + j] - ox) * os3 + (Y[10 * B + j] - oy) * os4)"
        f" + (Y[11 * B + j] - oz) * os5);",
        f"{I}OS[j] = (on & os_on) ? tqb_max(OS[j], ov) : OS[j];",
        f"{I}KL[j] = on ? (double)k : KL[j];",
    ]
    return "\n".join(out)


