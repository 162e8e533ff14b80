"""Taichi kernels of the tendon arm: the arithmetic of :mod:`softsim.arm.kernels`, one thread per world.

The same discrete Cosserat rod (Gazzola et al. 2018, models.md 1.2-1.3), the same five stages of a
position-Verlet step and the same precisions: node positions and element frames in float64, strains
formed in float64 and carried on in float32, everything else float32 (kernels.py says why). Conventions
are those of kernels.py: a leading world axis, per-world parameters read at ``w % shape[0]``, element
``j`` between nodes ``j`` and ``j + 1``, quaternions stored (x, y, z, w) and taking material components to
lab components.

The structure is that of Warp's fused CPU kernel: the outermost loop runs over worlds, which Taichi spreads
over its threads (every core of the CPU, or one CUDA thread per world), and each world runs every substep
of the five stages in order, so each world's sums run in a fixed order and two runs are identical.
The results agree with Warp's to float32 rounding, not bit for bit (the compilers order a few
operations differently); tests/softsim/test_arm_taichi.py bounds the difference.
"""

from softsim.taichi_device import taichi

ti = taichi()

TENDON_COUNT = 4

f32, f64 = ti.f32, ti.f64
vec3 = ti.types.vector(3, f32)
vec3d = ti.types.vector(3, f64)
quat = ti.types.vector(4, f32)  # (x, y, z, w)
quatd = ti.types.vector(4, f64)

A1 = ti.types.ndarray(dtype=f32, ndim=1)
A2 = ti.types.ndarray(dtype=f32, ndim=2)
V1 = ti.types.ndarray(dtype=vec3, ndim=1)
V2 = ti.types.ndarray(dtype=vec3, ndim=2)
V2d = ti.types.ndarray(dtype=vec3d, ndim=2)
V1d = ti.types.ndarray(dtype=vec3d, ndim=1)
Q2d = ti.types.ndarray(dtype=quatd, ndim=2)
Q1d = ti.types.ndarray(dtype=quatd, ndim=1)


# ---- quaternions (Warp's formulas, so that the two backends round alike) ----------------------------
@ti.func
def quat_mul(a, b):
    """Hamilton product a b of (x, y, z, w) quaternions."""
    return ti.Vector(
        [
            a[3] * b[0] + b[3] * a[0] + a[1] * b[2] - b[1] * a[2],
            a[3] * b[1] + b[3] * a[1] + a[2] * b[0] - b[2] * a[0],
            a[3] * b[2] + b[3] * a[2] + a[0] * b[1] - b[0] * a[1],
            a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
        ]
    )


@ti.func
def quat_conj(q):
    return ti.Vector([-q[0], -q[1], -q[2], q[3]])


@ti.func
def quat_rotate(q, x):
    """Lab components of the material vector x: R(q) x."""
    axis = ti.Vector([q[0], q[1], q[2]])
    return x * (2.0 * q[3] * q[3] - 1.0) + axis.cross(x) * q[3] * 2.0 + axis * axis.dot(x) * 2.0


@ti.func
def quat_rotate_inv(q, x):
    """Material components of the lab vector x: R(q)^T x."""
    axis = ti.Vector([q[0], q[1], q[2]])
    return x * (2.0 * q[3] * q[3] - 1.0) - axis.cross(x) * q[3] * 2.0 + axis * axis.dot(x) * 2.0


@ti.func
def quat_exp(phi):
    """Unit float32 quaternion of the rotation vector phi, safe at phi = 0 (kernels.quat_exp)."""
    a2 = phi.dot(phi)
    s = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
    if a2 > 2.5e-3:
        angle = ti.sqrt(a2)
        s = ti.sin(0.5 * angle) / angle
        c = ti.cos(0.5 * angle)
    return ti.Vector([phi[0] * s, phi[1] * s, phi[2] * s, c], dt=f32)


@ti.func
def rotate_by(q, r):
    """q r for a float64 frame q and a float32 increment r, renormalised, in float64."""
    p = quat_mul(q, ti.cast(r, f64))
    return p / p.norm()


@ti.func
def quat_rotation_vector64(r):
    """Rotation vector 2 log(r) of a float64 unit quaternion, shortest arc, returned in float32."""
    v = ti.Vector([r[0], r[1], r[2]], dt=f64)
    c = r[3]
    if c < 0.0:
        v = -v
        c = -c
    s2 = v.dot(v)
    z2 = s2 / (c * c)
    scale = (ti.cast(2.0, f64) / c) * (1.0 - z2 / 3.0 + z2 * z2 / 5.0)
    if z2 > 2.5e-3:
        s = ti.sqrt(s2)
        scale = 2.0 * ti.atan2(s, c) / s
    return ti.cast(v * scale, f32)


@ti.func
def per_world(a: ti.template(), w):
    return a[w % a.shape[0]]


@ti.func
def stepper_update(theta, rate, command, dt, gain, rate_limit, accel_limit):
    """Position-controlled stepper (kernels.stepper_update); returns (angle, rate)."""
    err = command - theta
    mag = ti.min(gain * ti.abs(err), rate_limit)
    mag = ti.min(mag, ti.sqrt(2.0 * accel_limit * ti.abs(err) + 1.0e-20))
    sign = ti.cast(0.0, f32)
    if err > 0.0:
        sign = 1.0
    elif err < 0.0:
        sign = -1.0
    dv = accel_limit * dt
    new_rate = rate + ti.math.clamp(sign * mag - rate, -dv, dv)
    return theta + dt * new_rate, new_rate


@ti.kernel
def fused_steps(
    # rod parameters (kernels.RodParams)
    rest_length: A1,
    rest_voronoi: A1,
    rest_curvature: V1,
    shear_matrix: V1,
    bend_matrix: V1,
    linear_density: A1,
    inertia_density: V1,
    translational_damping: A1,
    rotational_damping: A1,
    gravity: V1,
    base_position: V1d,
    base_orientation: Q1d,
    tendon_offset: V1,
    tendon_stiffness: A1,
    tendon_pretension: A1,
    tendon_slack: A2,
    rest_path_offset: A1,
    capstan_radius: f32,
    capstan_rate_limit: f32,
    capstan_accel_limit: f32,
    capstan_gain: f32,
    # input state and control
    command: A2,
    tip_force: V1,
    tip_couple: V1,
    dt: f32,
    substeps: ti.i32,
    spread: ti.template(),
    # scratch, (W, N) unless noted
    x_mid: V2d,  # (W, N + 1)
    q_mid: Q2d,
    dilatation: A2,
    shear_strain: V2,
    dilatation_rate: A2,
    curvature: V2,
    internal_force: V2,
    node_force: V2,
    couple_bend: V2,
    couple_transport: V2,
    # working state: holds the input state on entry, the advanced state on return
    x: V2d,
    v: V2,
    q: Q2d,
    omega: V2,
    theta: A2,
    rate: A2,
    tension: A2,
):
    n = rest_length.shape[0]
    e3 = ti.Vector([0.0, 0.0, 1.0], dt=f32)
    # Taichi's CPU backend hands out a parallel loop in tasks of at least 512 iterations (its adaptive
    # block size; loop_config(block_dim=...) does not lower it): a loop over the worlds alone would run
    # up to 512 worlds on one thread. So the loop runs over `spread` iterations per world and the first
    # of each does the world's work: one world per task on the CPU (spread = 512; the 511 empty
    # iterations cost some 0.1 us per world and launch), one thread per world on CUDA (spread = 1).
    for t in range(x.shape[0] * spread):
        if t % spread == 0:
            w = t // spread
            half_dt = 0.5 * dt
            decay_v = ti.exp(-per_world(translational_damping, w) * dt)
            decay_omega = ti.exp(-per_world(rotational_damping, w) * dt)
            rho_a = per_world(linear_density, w)
            inertia_density_w = per_world(inertia_density, w)
            shear_w = per_world(shear_matrix, w)
            bend_w = per_world(bend_matrix, w)
            gravity_w = per_world(gravity, w)
            base_x = per_world(base_position, w)
            base_q = per_world(base_orientation, w)
            k_t = per_world(tendon_stiffness, w)
            pretension = per_world(tendon_pretension, w)
            path_offset = per_world(rest_path_offset, w)
            slack_row = w % tendon_slack.shape[0]
            for _step in range(substeps):
                # 1. opening half drift
                for i in range(n + 1):
                    x_mid[w, i] = x[w, i] + ti.cast(half_dt * v[w, i], f64)
                    if i < n:
                        q_mid[w, i] = rotate_by(q[w, i], quat_exp(half_dt * omega[w, i]))
                # 2. strains, and the tendon path sums in element order
                path_stretch = ti.cast(0.0, f32)
                path_bend = ti.Vector([0.0, 0.0, 0.0], dt=f32)
                for j in range(n):
                    d = x_mid[w, j + 1] - x_mid[w, j]
                    length = d.norm()
                    l0 = rest_length[j]
                    dilatation[w, j] = ti.cast(length, f32) / l0
                    sigma = ti.cast(
                        quat_rotate_inv(q_mid[w, j], d) / ti.cast(l0, f64) - ti.Vector([0.0, 0.0, 1.0], dt=f64), f32
                    )
                    shear_strain[w, j] = sigma
                    dilatation_rate[w, j] = ti.cast(d / length, f32).dot(v[w, j + 1] - v[w, j]) / l0
                    qa = base_q
                    if j > 0:
                        qa = q_mid[w, j - 1]
                    kappa = quat_rotation_vector64(quat_mul(quat_conj(qa), q_mid[w, j])) / rest_voronoi[j]
                    curvature[w, j] = kappa
                    path_stretch += l0 * sigma[2]
                    path_bend += rest_voronoi[j] * kappa
                # 3. steppers and tendon tension (rest-strain model T1)
                for k in ti.static(range(TENDON_COUNT)):
                    angle, new_rate = stepper_update(
                        theta[w, k],
                        rate[w, k],
                        command[w, k],
                        dt,
                        capstan_gain,
                        capstan_rate_limit,
                        capstan_accel_limit,
                    )
                    theta[w, k] = angle
                    rate[w, k] = new_rate
                    path = path_stretch - path_bend.dot(e3.cross(tendon_offset[k]))
                    free = path_offset - pretension / k_t - capstan_radius * angle + tendon_slack[slack_row, k]
                    tension[w, k] = ti.max(0.0, k_t * (path - free))
                # 4. internal force and couple (opposite tendons summed pairwise, as kernels.internal_at)
                t0, t1, t2, t3 = tension[w, 0], tension[w, 1], tension[w, 2], tension[w, 3]
                total = (t0 + t2) + (t1 + t3)
                moment = (t0 * e3.cross(tendon_offset[0]) + t2 * e3.cross(tendon_offset[2])) + (
                    t1 * e3.cross(tendon_offset[1]) + t3 * e3.cross(tendon_offset[3])
                )
                for j in range(n):
                    stretch = shear_strain[w, j] + e3
                    e = dilatation[w, j]
                    om = omega[w, j]
                    spin = om.dot(inertia_density_w * om)
                    nj = (
                        shear_w * shear_strain[w, j]
                        + ti.Vector([0.0, 0.0, total])
                        + stretch * (0.5 * spin / (e * e * e))
                    )
                    internal_force[w, j] = nj
                    node_force[w, j] = quat_rotate(ti.cast(q_mid[w, j], f32), nj)
                    kappa = curvature[w, j]
                    tau = bend_w * (kappa - rest_curvature[j]) - moment
                    couple_bend[w, j] = tau
                    couple_transport[w, j] = kappa.cross(tau) * rest_voronoi[j]
                # 5. kick, damping, clamp, closing half drift
                for i in range(n + 1):
                    if i == 0:
                        x[w, 0] = base_x
                        v[w, 0] = ti.Vector([0.0, 0.0, 0.0], dt=f32)
                    else:
                        length = 0.5 * rest_length[i - 1]
                        if i < n:
                            length += 0.5 * rest_length[i]
                        m = rho_a * length
                        force = m * gravity_w - node_force[w, i - 1]
                        if i < n:
                            force += node_force[w, i]
                        else:
                            force += tip_force[w]
                        vi = (v[w, i] + (dt / m) * force) * decay_v
                        v[w, i] = vi
                        x[w, i] = x_mid[w, i] + ti.cast(half_dt * vi, f64)
                    if i < n:
                        j = i
                        e = dilatation[w, j]
                        torque = -couple_bend[w, j]
                        start_weight = 0.5
                        if j == 0:
                            start_weight = 1.0
                        torque += start_weight * couple_transport[w, j]
                        if j + 1 < n:
                            torque += couple_bend[w, j + 1] + 0.5 * couple_transport[w, j + 1]
                        else:
                            torque += quat_rotate_inv(ti.cast(q_mid[w, j], f32), tip_couple[w])
                        l0 = rest_length[j]
                        stretch = shear_strain[w, j] + e3
                        torque += stretch.cross(internal_force[w, j]) * l0
                        inertia = inertia_density_w * l0
                        om = omega[w, j]
                        j_omega = inertia * om / e
                        torque += j_omega.cross(om) + j_omega * (dilatation_rate[w, j] / e)
                        om_new = (om + dt * e * (torque / inertia)) * decay_omega
                        omega[w, j] = om_new
                        q[w, j] = rotate_by(q_mid[w, j], quat_exp(half_dt * om_new))


class FusedStepper:
    """Runs :func:`fused_steps` on a model's Warp state through zero-copy views, with its own scratch."""

    def __init__(self, model):
        from softsim.taichi_device import init_for, view

        init_for(model.device)
        self._view = view
        w, n = model.world_count, model.element_count
        p = model.params
        self._params = [
            view(a)
            for a in (
                p.rest_length,
                p.rest_voronoi,
                p.rest_curvature,
                p.shear_matrix,
                p.bend_matrix,
                p.linear_density,
                p.inertia_density,
                p.translational_damping,
                p.rotational_damping,
                p.gravity,
                p.base_position,
                p.base_orientation,
                p.tendon_offset,
                p.tendon_stiffness,
                p.tendon_pretension,
                p.tendon_slack,
                p.rest_path_offset,
            )
        ]
        self._scalars = [
            float(p.capstan_radius),
            float(p.capstan_rate_limit),
            float(p.capstan_accel_limit),
            float(p.capstan_gain),
        ]
        self._scratch = [ti.ndarray(vec3d, (w, n + 1)), ti.ndarray(quatd, (w, n))]
        self._scratch += [ti.ndarray(f32, (w, n)) if k in (0, 2) else ti.ndarray(vec3, (w, n)) for k in range(8)]
        self._spread = 512 if model.device == "cpu" else 1  # iterations per world (see fused_steps)
        self._cuda = model.device != "cpu"

    def step(self, state_in, state_out, control, dt: float, substeps: int) -> None:
        if state_out is not state_in:
            state_out.assign(state_in)
        if self._cuda:
            import warp as wp

            wp.synchronize()  # Warp's stream and Taichi's are not ordered
        v = self._view
        fused_steps(
            *self._params,
            *self._scalars,
            v(control.capstan_angle_command),
            v(control.tip_force),
            v(control.tip_couple),
            float(dt),
            int(substeps),
            self._spread,
            *self._scratch,
            v(state_out.node_position),
            v(state_out.node_velocity),
            v(state_out.element_orientation),
            v(state_out.element_angular_velocity),
            v(state_out.capstan_angle),
            v(state_out.capstan_rate),
            v(state_out.tendon_tension),
        )
        ti.sync()
