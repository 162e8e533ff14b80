"""Warp kernels of the discrete Cosserat rod with tendons (Gazzola et al. 2018, models.md 1.2-1.3).

Conventions (STYLE.md): every array has a leading world axis ``w``; a per-world parameter has leading size
1 or world_count and is read at ``w % shape[0]``. Element ``j`` joins nodes ``j`` and ``j + 1``. Voronoi
index ``j`` is the *start* of element ``j``: index 0 is the clamp (a ghost element carrying the fixed
base frame, Voronoi rest length l_0 / 2), index ``j >= 1`` lies between elements ``j - 1`` and ``j``.
Quaternions ``q_j`` take material components to lab components (R_j = Q_j^T); angular velocities are
in material components.

Node positions and element frames are float64, everything else float32. Positions near 0.3 m carry only
3e-8 m of float32 resolution and float32 frames round by ~3e-8 rad per step; fed through the stiff axial,
tendon and shear-rotation springs, that rounding heated an undamped rod by 3.6 % of its energy over 100
periods (positions) and by ~5e-10 J per period whatever the amplitude (frames), measured here. Strains are
formed in float64 and then carried on in float32.

One step of position Verlet (models.md 1.2) is five per-index bodies, written once as ``@wp.func`` and
run either as five kernels over (world, index) (``*_kernel``: CUDA, and the differentiable path under
``wp.Tape``, every stage writing fresh arrays) or as loops inside one thread per world that advances many
substeps per launch (``fused_steps_kernel``: the CPU path, where Warp runs kernels on one thread and the
per-launch cost would otherwise dominate: 5 launches per step cost about 5x the step's arithmetic for
N = 40, measured in benchmarks/rod_throughput.py).

  1. drift:    x += dt/2 v,  q <- q exp(dt/2 omega)
  2. strain:   dilatation e, shear/stretch strain sigma, dilatation rate, Voronoi curvature kappa
  3. tendons:  stepper update, tendon path length, tension (unilateral)
  4. internal: n = S sigma + sum T e3 + omega^T (rho I) omega / (2 e^2) t;
               tau = B (kappa - kappa0) - sum T e3 x rho  (rest-strain model T1)
  5. kick:     v, omega from the balance laws, exponential damping, clamp, then the closing drift
"""

from __future__ import annotations

import warp as wp

TENDON_COUNT = 4


# Flush-to-zero / denormals-are-zero for the CPU loop. A settling rod decays its velocities into float32
# denormals, whose arithmetic is ~100x slower on x86: a rod at rest stepped at 26 us/step against 3.9 us
# moving (N = 40, measured here). The fused kernel sets FTZ|DAZ in MXCSR for its own duration and restores
# the caller's mode; CUDA flushes denormals in its own way, so the snippet is CPU/x86 only.
@wp.func_native(
    """
#if defined(__x86_64__) && !defined(__CUDA_ARCH__)
    unsigned int csr = __builtin_ia32_stmxcsr();
    __builtin_ia32_ldmxcsr(csr | 0x8040u);
    return (int)csr;
#else
    return 0;
#endif
"""
)
def cpu_flush_denormals() -> int: ...


@wp.func_native(
    """
#if defined(__x86_64__) && !defined(__CUDA_ARCH__)
    __builtin_ia32_ldmxcsr((unsigned int)csr);
#endif
"""
)
def cpu_restore_float_mode(csr: int): ...


@wp.struct
class RodParams:
    """Static rod parameters on the device (see softsim.arm.model.Model for units and shapes)."""

    rest_length: wp.array(dtype=float)
    rest_voronoi: wp.array(dtype=float)
    rest_curvature: wp.array(dtype=wp.vec3)
    shear_matrix: wp.array(dtype=wp.vec3)
    bend_matrix: wp.array(dtype=wp.vec3)
    linear_density: wp.array(dtype=float)
    inertia_density: wp.array(dtype=wp.vec3)
    translational_damping: wp.array(dtype=float)
    rotational_damping: wp.array(dtype=float)
    gravity: wp.array(dtype=wp.vec3)
    base_position: wp.array(dtype=wp.vec3d)
    base_orientation: wp.array(dtype=wp.quatd)
    tendon_offset: wp.array(dtype=wp.vec3)
    tendon_stiffness: wp.array(dtype=float)
    tendon_pretension: wp.array(dtype=float)
    tendon_slack: wp.array2d(dtype=float)
    rest_path_offset: wp.array(dtype=float)
    capstan_radius: float
    capstan_rate_limit: float
    capstan_accel_limit: float
    capstan_gain: float
    element_count: int


@wp.struct
class RodScratch:
    """Intermediate per-step quantities, shape (world_count, element_count) unless noted."""

    node_position_mid: wp.array2d(dtype=wp.vec3d)  # (W, N + 1) positions after the opening half drift [m]
    orientation_mid: wp.array2d(dtype=wp.quatd)  # frames after the opening half drift (float64)
    dilatation: wp.array2d(dtype=float)  # e_j = l_j / l0_j
    shear_strain: wp.array2d(dtype=wp.vec3)  # sigma_j, material frame
    dilatation_rate: wp.array2d(dtype=float)  # de_j/dt [1/s]
    curvature: wp.array2d(dtype=wp.vec3)  # kappa_j at Voronoi j [1/m], material frame
    internal_force: wp.array2d(dtype=wp.vec3)  # n_j [N], material frame
    node_force: wp.array2d(dtype=wp.vec3)  # Q_j^T n_j [N], lab frame
    couple_bend: wp.array2d(dtype=wp.vec3)  # tau_j [N m]
    couple_transport: wp.array2d(dtype=wp.vec3)  # kappa_j x tau_j D0_j [N m]
    path_stretch: wp.array(dtype=float)  # (W,) sum_j l0_j sigma_j . e3, the path's stretch [m]
    path_bend: wp.array(dtype=wp.vec3)  # (W,) sum_j D0_j kappa_j [rad]
    path_stretch_part: wp.array2d(dtype=float)  # l0_j sigma_j . e3, summed in order when `ordered`
    path_bend_part: wp.array2d(dtype=wp.vec3)  # D0_j kappa_j, ditto


@wp.func
def quat_exp(phi: wp.vec3):
    """Unit quaternion of the rotation vector phi (axis * angle), safe at phi = 0.

    Half-step rotations are ~1e-4 rad, so below 0.05 rad a Taylor series replaces sin/cos (truncation
    a^6 / 46080 < 4e-13, far below float32 resolution); this halves the cost of a CPU step.
    """
    a2 = wp.dot(phi, phi)
    s = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    if a2 > 2.5e-3:
        angle = wp.sqrt(a2)
        s = wp.sin(0.5 * angle) / angle
        c = wp.cos(0.5 * angle)
    return wp.quat(phi[0] * s, phi[1] * s, phi[2] * s, c)


@wp.func
def quat_rotation_vector(r: wp.quat):
    """Rotation vector 2 log(r) of a unit quaternion, shortest arc, safe at the identity.

    2 atan(z) / s with z = s / c; below z = 0.05 the series 1 - z^2/3 + z^4/5 (truncation z^6 / 7 < 3e-9).
    """
    v = wp.vec3(r[0], r[1], r[2])
    c = r[3]
    if c < 0.0:
        v = -v
        c = -c
    s2 = wp.dot(v, v)
    z2 = s2 / (c * c)
    scale = (2.0 / c) * (1.0 - z2 / 3.0 + z2 * z2 / 5.0)
    if z2 > 2.5e-3:
        s = wp.sqrt(s2)
        scale = 2.0 * wp.atan2(s, c) / s
    return v * scale


@wp.func
def quat_rotation_vector64(r: wp.quatd):
    """Float64 :func:`quat_rotation_vector`, returned in float32 (the curvature of two float64 frames)."""
    v = wp.vec3d(r[0], r[1], r[2])
    c = r[3]
    if c < wp.float64(0.0):
        v = -v
        c = -c
    s2 = wp.dot(v, v)
    z2 = s2 / (c * c)
    scale = (wp.float64(2.0) / c) * (wp.float64(1.0) - z2 / wp.float64(3.0) + z2 * z2 / wp.float64(5.0))
    if z2 > wp.float64(2.5e-3):
        s = wp.sqrt(s2)
        scale = wp.float64(2.0) * wp.atan2(s, c) / s
    return wp.vec3(v * scale)


@wp.func
def rotate_by(q: wp.quatd, r: wp.quat):
    """q * r for a float64 frame q and a float32 increment r, renormalised, in float64."""
    return wp.normalize(q * wp.quatd(r))


@wp.func
def node_mass(p: RodParams, w: int, i: int):
    """Lumped node mass [kg]: half of each adjacent element's rho A l0."""
    n = p.element_count
    length = float(0.0)
    if i > 0:
        length += 0.5 * p.rest_length[i - 1]
    if i < n:
        length += 0.5 * p.rest_length[i]
    return p.linear_density[w % p.linear_density.shape[0]] * length


# ---- stage 1: opening half drift ---------------------------------------------------------------------
@wp.func
def drift_at(
    p: RodParams,
    x: wp.array2d(dtype=wp.vec3d),
    v: wp.array2d(dtype=wp.vec3),
    q: wp.array2d(dtype=wp.quatd),
    omega: wp.array2d(dtype=wp.vec3),
    half_dt: float,
    w: int,
    begin: int,
    end: int,
    s: RodScratch,
):
    x_mid = s.node_position_mid
    q_mid = s.orientation_mid
    for i in range(begin, end):
        if i == 0:  # reset the tendon path sums that the strain stage accumulates
            s.path_stretch[w] = 0.0
            s.path_bend[w] = wp.vec3(0.0, 0.0, 0.0)
        x_mid[w, i] = x[w, i] + wp.vec3d(half_dt * v[w, i])
        if i < p.element_count:
            q_mid[w, i] = rotate_by(q[w, i], quat_exp(half_dt * omega[w, i]))


# ---- stage 2: strains -------------------------------------------------------------------------------
@wp.func
def strain_at(
    p: RodParams,
    x: wp.array2d(dtype=wp.vec3d),
    q: wp.array2d(dtype=wp.quatd),
    v: wp.array2d(dtype=wp.vec3),
    w: int,
    begin: int,
    end: int,
    ordered: int,
    s: RodScratch,
):
    for j in range(begin, end):
        # Shear/stretch strain sigma = e Q t - e3 = Q (x_{j+1} - x_j) / l0 - e3 [G18 eq. 2.9], formed in
        # float64 from float64 positions and frames, the subtraction of e3 included (in float32 it would
        # cancel to a 6e-8 quantum, 2e-10 m per element on the tendon path).
        d = x[w, j + 1] - x[w, j]
        length = wp.length(d)
        l0 = p.rest_length[j]
        e = float(length) / l0
        s.dilatation[w, j] = e
        s.shear_strain[w, j] = wp.vec3(wp.quat_rotate_inv(q[w, j], d) / wp.float64(l0) - wp.vec3d(0.0, 0.0, 1.0))
        s.dilatation_rate[w, j] = wp.dot(wp.vec3(d / length), v[w, j + 1] - v[w, j]) / l0
        # Curvature at Voronoi j: rotation vector of Q_{j-1} -> Q_j over D0_j [G18 eq. 2.11]; the ghost
        # element j - 1 = -1 is the clamp frame, its Voronoi domain is the first half element.
        qa = p.base_orientation[w % p.base_orientation.shape[0]]
        if j > 0:
            qa = q[w, j - 1]
        kappa = quat_rotation_vector64(wp.quat_inverse(qa) * q[w, j]) / p.rest_voronoi[j]
        s.curvature[w, j] = kappa
        # Tendon path sums (stage 3). As atomic adds they are differentiable, unlike a loop-carried sum, and
        # in order when one thread runs every j (the fused kernel); with one thread per element (CUDA) the
        # order of float atomics varies from run to run, so `ordered` stores the terms for stage 3 to sum
        # in order instead (deterministic, the fused kernel's order).
        # The stretch term is the deviation l0 sigma . e3 from the rest length (about 1e-3 m), not the
        # length l0 (1 + sigma . e3): a float32 sum of the whole 0.3 m path would carry a 3e-8 m quantum,
        # 6e-4 N of tension at the default tendon stiffness; the deviation's is some 1e-10 m.
        stretch_term = l0 * s.shear_strain[w, j][2]
        bend_term = p.rest_voronoi[j] * kappa
        if ordered != 0:
            s.path_stretch_part[w, j] = stretch_term
            s.path_bend_part[w, j] = bend_term
        else:
            wp.atomic_add(s.path_stretch, w, stretch_term)
            wp.atomic_add(s.path_bend, w, bend_term)


# ---- stage 3: steppers and tendon tension -------------------------------------------------------------
@wp.func
def stepper_update(p: RodParams, theta: float, rate: float, command: float, dt: float):
    """Position-controlled stepper: rate command min(k_p |e|, sqrt(2 a |e|), rate_max) toward the target
    (the sqrt term brakes in time), then acceleration-limited. Returns (angle, rate) as a vec2."""
    err = command - theta
    mag = wp.min(p.capstan_gain * wp.abs(err), p.capstan_rate_limit)
    mag = wp.min(mag, wp.sqrt(2.0 * p.capstan_accel_limit * wp.abs(err) + 1.0e-20))
    target_rate = wp.sign(err) * mag
    dv = p.capstan_accel_limit * dt
    new_rate = rate + wp.clamp(target_rate - rate, -dv, dv)
    # A vec2 rather than a tuple: Warp's adjoint of tuple-returning functions dropped this gradient.
    return wp.vec2(theta + dt * new_rate, new_rate)


@wp.func
def tendons_at(
    p: RodParams,
    s: RodScratch,
    theta_in: wp.array2d(dtype=float),
    rate_in: wp.array2d(dtype=float),
    command: wp.array2d(dtype=float),
    dt: float,
    w: int,
    ordered: int,
    theta_out: wp.array2d(dtype=float),
    rate_out: wp.array2d(dtype=float),
    tension_out: wp.array2d(dtype=float),
):
    # Tendon path length of the rest-strain model T1 (models.md 1.3):
    #   l_k = sum_j l0_j (1 + sigma_j . e3) - sum_j D0_j kappa_j . (e3 x rho_k),
    # the length whose tension T does the work of the T1 section force +T e3 and couple -T e3 x rho, so
    # tendons are conservative (energy tests hold with tendons); exact for a circular arc, first order in
    # shear and twist. The clamp's Voronoi domain (the first half element) is included. Lengths here are
    # taken relative to the rod's rest length L = sum_j l0_j (path and free length alike), so the float32
    # sums carry millimetres, not the whole path.
    pw = w % p.tendon_stiffness.shape[0]
    k_t = p.tendon_stiffness[pw]
    stretch = s.path_stretch[w]
    bend = s.path_bend[w]
    if ordered != 0:  # the terms strain_at stored, summed as the fused kernel's atomic adds are
        stretch = float(0.0)
        bend = wp.vec3(0.0, 0.0, 0.0)
        # Four elements' terms are loaded before any is added, so that on a GPU this thread waits for one
        # memory round trip per four elements, not per element (the reasoning; not yet timed on a card).
        # The adds keep the element order, so the sums are the same bit for bit.
        j = int(0)
        while j + 4 <= p.element_count:
            a0 = s.path_stretch_part[w, j]
            a1 = s.path_stretch_part[w, j + 1]
            a2 = s.path_stretch_part[w, j + 2]
            a3 = s.path_stretch_part[w, j + 3]
            b0 = s.path_bend_part[w, j]
            b1 = s.path_bend_part[w, j + 1]
            b2 = s.path_bend_part[w, j + 2]
            b3 = s.path_bend_part[w, j + 3]
            stretch += a0
            stretch += a1
            stretch += a2
            stretch += a3
            bend += b0
            bend += b1
            bend += b2
            bend += b3
            j += 4
        while j < p.element_count:
            stretch += s.path_stretch_part[w, j]
            bend += s.path_bend_part[w, j]
            j += 1
    pretension = p.tendon_pretension[w % p.tendon_pretension.shape[0]]
    for k in range(TENDON_COUNT):
        actuator = stepper_update(p, theta_in[w, k], rate_in[w, k], command[w, k], dt)
        theta = actuator[0]
        theta_out[w, k] = theta
        rate_out[w, k] = actuator[1]
        path = stretch - wp.dot(bend, wp.cross(wp.vec3(0.0, 0.0, 1.0), p.tendon_offset[k]))
        # Free length l0 - r_c theta + slack, with l0 set so that the straight rod at theta = 0, compressed
        # by the tendons, carries the pretension; T = max(0, k_t (l - l_free)) (models.md 1.3). Both less
        # L: rest_path_offset = rest_path_length - L, formed per world in float64 on the host.
        free = (
            p.rest_path_offset[w % p.rest_path_offset.shape[0]]
            - pretension / k_t
            - p.capstan_radius * theta
            + p.tendon_slack[w % p.tendon_slack.shape[0], k]
        )
        tension_out[w, k] = wp.max(0.0, k_t * (path - free))


# ---- stage 4: internal force and couple ----------------------------------------------------------------
@wp.func
def internal_at(
    p: RodParams,
    q: wp.array2d(dtype=wp.quatd),
    omega: wp.array2d(dtype=wp.vec3),
    tension: wp.array2d(dtype=float),
    w: int,
    begin: int,
    end: int,
    s: RodScratch,
):
    # Tendon rest-strain model T1 (models.md 1.3): sigma0_eff = sigma0 - S^-1 sum T e3 and
    # kappa0_eff = kappa0 + B^-1 sum T e3 x rho, i.e. the section force gains the tendon's tension +T e3
    # (so a free rod ends compressed by T / EA) and the couple gains rho x T e3 = -T e3 x rho.
    # Opposite tendons (0, 2 and 1, 3) are added pairwise first: float addition commutes, so a rod pulled
    # by tendon 0 and its mirror image pulled by tendon 2 get the same sums bit for bit (a plain running
    # sum rounds T0 + T1 + T2 and T2 + T1 + T0 differently once the tensions differ).
    e3 = wp.vec3(0.0, 0.0, 1.0)
    t0, t1, t2, t3 = tension[w, 0], tension[w, 1], tension[w, 2], tension[w, 3]
    total = (t0 + t2) + (t1 + t3)
    moment = (t0 * wp.cross(e3, p.tendon_offset[0]) + t2 * wp.cross(e3, p.tendon_offset[2])) + (
        t1 * wp.cross(e3, p.tendon_offset[1]) + t3 * wp.cross(e3, p.tendon_offset[3])
    )
    shear = p.shear_matrix[w % p.shear_matrix.shape[0]]
    bend = p.bend_matrix[w % p.bend_matrix.shape[0]]
    inertia_density = p.inertia_density[w % p.inertia_density.shape[0]]
    for j in range(begin, end):
        stretch = s.shear_strain[w, j] + wp.vec3(0.0, 0.0, 1.0)  # e Q t, material frame
        e = s.dilatation[w, j]
        om = omega[w, j]
        # Reaction of the stretch-dependent rotary inertia: the element's rotational kinetic energy is
        # 1/2 omega^T J omega / e (angular momentum J omega / e), so the dilatation-rate couple below feeds
        # it 1/2 omega^T J omega (de/dt) / e^2. Lagrange's equation for the nodes returns that power as
        # the force -1/2 omega^T J omega / e^2 de/dx, i.e. an extra tension omega^T (rho I) omega / (2 e^2)
        # along the tangent t = (sigma + e3) / e. Without it axial vibration pumps the rotations
        # (docs/rod.md, item 6); along t it adds nothing to the shear-stretch couple.
        spin = wp.dot(om, wp.cw_mul(inertia_density, om))
        n = wp.cw_mul(shear, s.shear_strain[w, j]) + wp.vec3(0.0, 0.0, total) + stretch * (0.5 * spin / (e * e * e))
        s.internal_force[w, j] = n
        # Node force Q^T n and shear-stretch couple (sigma + e3) x n l0 are the exact gradients of the
        # elastic energy 1/2 sigma^T S sigma l0 (PyElastica divides the force by e, which makes the static
        # extension e = 1 / (1 - F/EA), 1 % off F L / EA at this strain; docs/rod.md).
        s.node_force[w, j] = wp.quat_rotate(wp.quat(q[w, j]), n)
        kappa = s.curvature[w, j]
        # Couples without PyElastica's 1 / eps^3: the node forces carry no reciprocal term of that factor,
        # so with it bending was not conservative, and axial vibration pumped energy into the rotations until
        # the rod flipped over (docs/rod.md, item 6). These couples are the gradient of
        # 1/2 (kappa - kappa0)^T B (kappa - kappa0) D0, the energy diagnostics.energy evaluates.
        tau = wp.cw_mul(bend, kappa - p.rest_curvature[j]) - moment
        s.couple_bend[w, j] = tau
        s.couple_transport[w, j] = wp.cross(kappa, tau) * p.rest_voronoi[j]


@wp.func
def damping_decay(p: RodParams, w: int, dt: float):
    """Exponential damper factors exp(-nu dt) for velocities and angular velocities (PyElastica
    AnalyticalLinearDamper; unconditionally stable, models.md 1.2)."""
    nu_t = p.translational_damping[w % p.translational_damping.shape[0]]
    nu_r = p.rotational_damping[w % p.rotational_damping.shape[0]]
    return wp.exp(-nu_t * dt), wp.exp(-nu_r * dt)


# ---- stage 5: kick, damping, clamp, closing half drift ----------------------------------------------
@wp.func
def kick_at(
    p: RodParams,
    v: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
    tip_force: wp.array(dtype=wp.vec3),
    tip_couple: wp.array(dtype=wp.vec3),
    s: RodScratch,
    dt: float,
    decay_v: float,
    decay_omega: float,
    w: int,
    begin: int,
    end: int,
    open_next: int,
    x_out: wp.array2d(dtype=wp.vec3d),
    v_out: wp.array2d(dtype=wp.vec3),
    q_out: wp.array2d(dtype=wp.quatd),
    omega_out: wp.array2d(dtype=wp.vec3),
):
    # With open_next, the next step's opening half drift (drift_at's arithmetic on the values just
    # computed) is written into the midpoint arrays too, so a chain of staged steps needs no drift kernel
    # after the first. Each index reads only its own midpoint entries, before overwriting them.
    n = p.element_count
    half_dt = 0.5 * dt
    for i in range(begin, end):
        # Node i: m v' = Delta^h(Q^T n) + m g + F_ext (models.md 1.2); node 0 is clamped.
        if i == 0:
            x_out[w, 0] = p.base_position[w % p.base_position.shape[0]]
            v_out[w, 0] = wp.vec3(0.0, 0.0, 0.0)
            if open_next != 0:
                s.node_position_mid[w, 0] = p.base_position[w % p.base_position.shape[0]]
        else:
            m = node_mass(p, w, i)
            force = m * p.gravity[w % p.gravity.shape[0]] - s.node_force[w, i - 1]
            if i < n:
                force += s.node_force[w, i]
            else:
                force += tip_force[w]
            vi = (v[w, i] + (dt / m) * force) * decay_v
            v_out[w, i] = vi
            xi = s.node_position_mid[w, i] + wp.vec3d(half_dt * vi)
            x_out[w, i] = xi
            if open_next != 0:
                s.node_position_mid[w, i] = xi + wp.vec3d(half_dt * vi)
        # Element i: (J/e) omega' = Delta^h(tau) + A^h(kappa x tau D0) + (e Q t x n) l0
        #            + (J omega / e) x omega + (J omega / e)(de/dt)/e + C_ext   [G18 eq. 2.14; PyElastica].
        if i < n:
            j = i
            e = s.dilatation[w, j]
            torque = -s.couple_bend[w, j]
            # A^h: the clamp's Voronoi domain lies wholly inside element 0; interior domains split in half.
            start_weight = 0.5
            if j == 0:
                start_weight = 1.0
            torque += start_weight * s.couple_transport[w, j]
            if j + 1 < n:
                torque += s.couple_bend[w, j + 1] + 0.5 * s.couple_transport[w, j + 1]
            else:
                torque += wp.quat_rotate_inv(wp.quat(s.orientation_mid[w, j]), tip_couple[w])
            l0 = p.rest_length[j]
            stretch = s.shear_strain[w, j] + wp.vec3(0.0, 0.0, 1.0)  # e Q t, material frame
            torque += wp.cross(stretch, s.internal_force[w, j]) * l0
            inertia = p.inertia_density[w % p.inertia_density.shape[0]] * l0
            om = omega[w, j]
            j_omega = wp.cw_mul(inertia, om) / e
            torque += wp.cross(j_omega, om) + j_omega * (s.dilatation_rate[w, j] / e)
            om_new = (om + dt * e * wp.cw_div(torque, inertia)) * decay_omega
            omega_out[w, j] = om_new
            qj = rotate_by(s.orientation_mid[w, j], quat_exp(half_dt * om_new))
            q_out[w, j] = qj
            if open_next != 0:
                s.orientation_mid[w, j] = rotate_by(qj, quat_exp(half_dt * om_new))


# ---- staged kernels (CUDA; differentiable path) ------------------------------------------------------
@wp.kernel
def drift_kernel(
    p: RodParams,
    x: wp.array2d(dtype=wp.vec3d),
    v: wp.array2d(dtype=wp.vec3),
    q: wp.array2d(dtype=wp.quatd),
    omega: wp.array2d(dtype=wp.vec3),
    half_dt: float,
    s: RodScratch,
):
    w, i = wp.tid()
    drift_at(p, x, v, q, omega, half_dt, w, i, i + 1, s)


@wp.kernel
def strain_kernel(p: RodParams, v: wp.array2d(dtype=wp.vec3), ordered: int, s: RodScratch):
    w, j = wp.tid()
    strain_at(p, s.node_position_mid, s.orientation_mid, v, w, j, j + 1, ordered, s)


@wp.kernel
def tendons_kernel(
    p: RodParams,
    theta_in: wp.array2d(dtype=float),
    rate_in: wp.array2d(dtype=float),
    command: wp.array2d(dtype=float),
    dt: float,
    ordered: int,
    s: RodScratch,
    theta_out: wp.array2d(dtype=float),
    rate_out: wp.array2d(dtype=float),
    tension_out: wp.array2d(dtype=float),
):
    w = wp.tid()
    tendons_at(
        p,
        s,
        theta_in,
        rate_in,
        command,
        dt,
        w,
        ordered,
        theta_out,
        rate_out,
        tension_out,
    )


@wp.kernel
def internal_kernel(p: RodParams, omega: wp.array2d(dtype=wp.vec3), tension: wp.array2d(dtype=float), s: RodScratch):
    w, j = wp.tid()
    internal_at(p, s.orientation_mid, omega, tension, w, j, j + 1, s)


@wp.kernel
def kick_kernel(
    p: RodParams,
    v: wp.array2d(dtype=wp.vec3),
    omega: wp.array2d(dtype=wp.vec3),
    tip_force: wp.array(dtype=wp.vec3),
    tip_couple: wp.array(dtype=wp.vec3),
    s: RodScratch,
    dt: float,
    open_next: int,
    x_out: wp.array2d(dtype=wp.vec3d),
    v_out: wp.array2d(dtype=wp.vec3),
    q_out: wp.array2d(dtype=wp.quatd),
    omega_out: wp.array2d(dtype=wp.vec3),
):
    w, i = wp.tid()
    decay_v, decay_omega = damping_decay(p, w, dt)
    kick_at(
        p,
        v,
        omega,
        tip_force,
        tip_couple,
        s,
        dt,
        decay_v,
        decay_omega,
        w,
        i,
        i + 1,
        open_next,
        x_out,
        v_out,
        q_out,
        omega_out,
    )


# ---- fused kernel (CPU): one thread per world, many substeps per launch ----------------------------
@wp.kernel
def fused_steps_kernel(
    p: RodParams,
    x_in: wp.array2d(dtype=wp.vec3d),
    v_in: wp.array2d(dtype=wp.vec3),
    q_in: wp.array2d(dtype=wp.quatd),
    omega_in: wp.array2d(dtype=wp.vec3),
    theta_in: wp.array2d(dtype=float),
    rate_in: wp.array2d(dtype=float),
    command: wp.array2d(dtype=float),
    tip_force: wp.array(dtype=wp.vec3),
    tip_couple: wp.array(dtype=wp.vec3),
    dt: float,
    substeps: int,
    s: RodScratch,
    x: wp.array2d(dtype=wp.vec3d),
    v: wp.array2d(dtype=wp.vec3),
    q: wp.array2d(dtype=wp.quatd),
    omega: wp.array2d(dtype=wp.vec3),
    theta: wp.array2d(dtype=float),
    rate: wp.array2d(dtype=float),
    tension: wp.array2d(dtype=float),
):
    # The output state is the working state: copy in, then update in place. Every stage writes only
    # entries no later read of the same stage needs, so in-place updates match the staged kernels.
    w = wp.tid()
    csr = cpu_flush_denormals()
    n = p.element_count
    for i in range(n + 1):
        x[w, i] = x_in[w, i]
        v[w, i] = v_in[w, i]
    for j in range(n):
        q[w, j] = q_in[w, j]
        omega[w, j] = omega_in[w, j]
    for k in range(TENDON_COUNT):
        theta[w, k] = theta_in[w, k]
        rate[w, k] = rate_in[w, k]
    half_dt = 0.5 * dt
    decay_v, decay_omega = damping_decay(p, w, dt)
    for _step in range(substeps):
        drift_at(p, x, v, q, omega, half_dt, w, 0, n + 1, s)
        strain_at(p, s.node_position_mid, s.orientation_mid, v, w, 0, n, 0, s)
        tendons_at(p, s, theta, rate, command, dt, w, 0, theta, rate, tension)
        internal_at(p, s.orientation_mid, omega, tension, w, 0, n, s)
        kick_at(p, v, omega, tip_force, tip_couple, s, dt, decay_v, decay_omega, w, 0, n + 1, 0, x, v, q, omega)
    cpu_restore_float_mode(csr)
