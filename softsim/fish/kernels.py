"""Warp kernels of the FSI-lite fish: planar four-link multibody + Lighthill reactive forces.

Equations are those of research/models.md section 2 ("2.2" below means models.md section 2.2).

Coordinates. The generalized coordinates are q = (x_c, y_c, theta, phi_1, phi_2): the position of the
structural centre of mass of the whole fish, the heading of the head and the two passive joint angles.
The servo angle phi_0 is prescribed (rheonomic). Absolute link angles are theta_k = theta + sum_{j<k} phi_j.
Choosing the centre of mass as the translational coordinate makes the structural mass matrix block
diagonal, so without external forces the translational rows read M_total * xdd_c = 0 and the linear
momentum is conserved to round-off (models.md 2.4.1), whatever the integrator.

Kinematics. Link k runs from its front point a_k (the nose for the head, else the joint in front of it)
backwards: p(sigma) = a_k - sigma e_k, sigma in [0, L_k], with e_k = (cos theta_k, sin theta_k) pointing to
the head (the tangent t_k of 2.2) and n_k = R_90 e_k. Relative to the head centre h, the velocity of a point
on link k is sum_{j<=k} rate_j R_90 (p - pivot_j) with pivot_0 = h, pivot_j = a_j and rates
(theta_dot, phi_0_dot, phi_1_dot, phi_2_dot). Subtracting the mass-weighted mean of these columns over the
link centroids gives the Jacobian with respect to q. Kane's method then gives
(M_b + M_a) qdd = sum J^T (F - m b) - sum r^T I alpha_b + Q_joint, with b the point acceleration at qdd = 0
(centripetal and prescribed-servo terms) and M_a the added mass of the fluid.

Integration. Classical fourth-order Runge-Kutta at a fixed step, several steps per launch and one thread per
world. Within a step the servo moves with constant acceleration (its rate is continuous and piecewise
linear), so the prescribed motion is smooth inside every step and never impulsive. The added mass sits inside
the mass matrix (2.5: a lagged added-mass force is unstable since m_a > m_link) and the 5 x 5 system is
solved in-thread by a Cholesky factorisation at every stage.

Tether (``FishConfig.tether``, models.md 2.4.4). A rigid mount holds the head centre and the heading fixed:
three constraints C qdd + b = 0 on the head's acceleration and angular acceleration, solved with Lagrange
multipliers through the 3 x 3 Schur complement C M^-1 C^T at every stage. The multipliers are the mount's
force and moment on the head; the kernel returns their mean over the launch, weighted as RK4 weights the
accelerations, so that it is the mount's impulse divided by the time. Off (the default), none of this runs.

Measured on Warp's CPU backend (one thread, 64 worlds): about 2.5 us per world-step with its four stages.
A semi-implicit Euler step, tried first, costs a quarter of that, but its velocity-form update lost about a
quarter of the energy per second of the free chain in air of the energy test at dt = 1 ms (first order);
RK4 keeps that energy within 1e-4.
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

vec5 = wp.types.vector(length=5, dtype=wp.float32)
"""Generalized coordinates / velocities / forces (x_c, y_c, theta, phi_1, phi_2)."""
mat55 = wp.types.matrix(shape=(5, 5), dtype=wp.float32)
"""Mass matrix in generalized coordinates."""
mat42 = wp.types.matrix(shape=(4, 2), dtype=wp.float32)
"""One vec2 per link (row k = link k)."""

PI = wp.constant(3.14159265358979)
TWO_PI = wp.constant(6.28318530717959)
# Three-point Gauss-Legendre rule on [-1, 1]; exact for the added-mass integral, whose integrand is
# quadratic in sigma on each link.
GAUSS_X = wp.constant(0.774596669241483)
GAUSS_W_END = wp.constant(0.555555555555556)
GAUSS_W_MID = wp.constant(0.888888888888889)


@wp.struct
class WorldParams:
    """Per-world scalar parameters, gathered once per thread (indices ``w % P`` already applied)."""

    link_mass: wp.vec4
    link_inertia: wp.vec4
    joint_stiffness: wp.vec2
    joint_damping: wp.vec2
    fluid_density: float
    added_mass_coefficient: float
    crossflow_coefficient: float
    skin_friction_coefficient: float
    head_drag_coefficient: float
    surge_added_mass_coefficient: float
    contact_stiffness: float
    contact_damping: float


@wp.struct
class SharedParams:
    """Parameters shared by every world: geometry, tank, obstacles and switches."""

    link_length: wp.array(dtype=float)
    link_depth: wp.array(dtype=float)
    link_perimeter: wp.array(dtype=float)
    link_radius: wp.array(dtype=float)
    tank_bounds: wp.array(dtype=float)
    obstacle_circles: wp.array(dtype=wp.vec3)
    fin_span: float
    head_volume: float
    head_frontal_area: float
    fluid_on: int
    walls_on: int
    tether_on: int


@wp.func
def perp(v: wp.vec2) -> wp.vec2:
    """Rotate by +90 degrees, R_90 v."""
    return wp.vec2(-v[1], v[0])


@wp.func
def cholesky_solve(a: mat55, b: vec5) -> vec5:
    """Solve a x = b for a symmetric positive definite 5 x 5 matrix (Cholesky, in-thread; 2.2)."""
    low = mat55()
    for j in range(5):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        d = wp.sqrt(s)
        low[j, j] = d
        for i in range(j + 1, 5):
            t = a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t / d
    y = vec5()
    for i in range(5):
        t = b[i]
        for k in range(i):
            t -= low[i, k] * y[k]
        y[i] = t / low[i, i]
    x = vec5()
    for ii in range(5):
        i = 4 - ii
        t = y[i]
        for k in range(i + 1, 5):
            t -= low[k, i] * x[k]
        x[i] = t / low[i, i]
    return x


@wp.func
def chain_frame(
    q: vec5,
    qd: vec5,
    servo_angle: float,
    servo_rate: float,
    link_length: wp.array(dtype=float),
    link_mass: wp.vec4,
):
    """Kinematics of the chain relative to the head centre (module docstring, 2.1).

    Returns:
        angle, rate: absolute link angles theta_k [rad] and rates [rad/s], vec4.
        e: unit tangent e_k per link (towards the head), mat42.
        front: front point a_k of each link relative to the head centre [m], mat42.
        front_centripetal: acceleration of a_k at zero joint accelerations, -sum rate_i^2 s_i [m/s^2].
        com_offset: centre of mass minus head centre [m], vec2.
        column_mean: mass-weighted mean over link centroids of the velocity column of each rate, mat42.
        centripetal_mean: mass-weighted mean of the centroid centripetal accelerations [m/s^2], vec2.
    """
    theta = q[2]
    angle = wp.vec4(theta, theta + servo_angle, theta + servo_angle + q[3], theta + servo_angle + q[3] + q[4])
    rate = wp.vec4(qd[2], qd[2] + servo_rate, qd[2] + servo_rate + qd[3], qd[2] + servo_rate + qd[3] + qd[4])
    e = mat42()
    for k in range(4):
        e[k] = wp.vec2(wp.cos(angle[k]), wp.sin(angle[k]))
    half_head = 0.5 * link_length[0]
    front = mat42()
    front_centripetal = mat42()
    front[0] = half_head * e[0]
    front_centripetal[0] = -rate[0] * rate[0] * half_head * e[0]
    front[1] = -half_head * e[0]
    front_centripetal[1] = rate[0] * rate[0] * half_head * e[0]
    for k in range(2, 4):
        lk = link_length[k - 1]
        front[k] = front[k - 1] - lk * e[k - 1]
        front_centripetal[k] = front_centripetal[k - 1] + rate[k - 1] * rate[k - 1] * lk * e[k - 1]

    total_mass = link_mass[0] + link_mass[1] + link_mass[2] + link_mass[3]
    com_offset = wp.vec2()
    centripetal_mean = wp.vec2()
    # weighted[j] = sum_{k >= j} mu_k (c_k - pivot_j); its R_90 is the mean column of rate j.
    weighted = mat42()
    for k in range(4):
        mu = link_mass[k] / total_mass
        half = 0.5 * link_length[k]
        centroid = front[k] - half * e[k]
        com_offset += mu * centroid
        centripetal_mean += mu * (front_centripetal[k] + rate[k] * rate[k] * half * e[k])
        weighted[0] = weighted[0] + mu * centroid
        for j in range(1, 4):
            if k >= j:
                weighted[j] = weighted[j] + mu * (centroid - front[j])
    column_mean = mat42()
    for j in range(4):
        column_mean[j] = perp(weighted[j])
    return angle, rate, e, front, front_centripetal, com_offset, column_mean, centripetal_mean


@wp.func
def point_jacobian(rel: wp.vec2, k: int, front: mat42, column_mean: mat42):
    """Jacobian of a point of link k at ``rel`` (relative to the head centre) with respect to q.

    Returns ``(jx, jy, servo_column)``: the x and y rows (vec5) of the 2 x 5 Jacobian and the velocity
    column of the prescribed servo rate (vec2), all with the centre-of-mass mean removed.
    """
    g0 = perp(rel) - column_mean[0]
    g1 = -column_mean[1]
    g2 = -column_mean[2]
    g3 = -column_mean[3]
    if k >= 1:
        g1 = g1 + perp(rel - front[1])
    if k >= 2:
        g2 = g2 + perp(rel - front[2])
    if k >= 3:
        g3 = g3 + perp(rel - front[3])
    jx = vec5(1.0, 0.0, g0[0], g2[0], g3[0])
    jy = vec5(0.0, 1.0, g0[1], g2[1], g3[1])
    return jx, jy, g1


@wp.func
def point_velocity(jx: vec5, jy: vec5, servo_column: wp.vec2, qd: vec5, servo_rate: float) -> wp.vec2:
    """Velocity of a point from its Jacobian rows, v = J qd + g_servo phi_0_dot [m/s]."""
    return wp.vec2(wp.dot(jx, qd), wp.dot(jy, qd)) + servo_rate * servo_column


@wp.func
def rotation_row(k: int) -> vec5:
    """Jacobian of the absolute angular velocity of link k with respect to qd."""
    r = vec5(0.0, 0.0, 1.0, 0.0, 0.0)
    if k >= 2:
        r[3] = 1.0
    if k >= 3:
        r[4] = 1.0
    return r


@wp.func
def capsule_segment(k: int, front: mat42, e: mat42, link_length: wp.array(dtype=float), radius: float):
    """End points (relative to the head centre) of the capsule axis of link k (2.2: links are capsules).

    The head capsule is inset by its radius so that its rounded tip is the nose.
    """
    a = front[k]
    b = front[k] - link_length[k] * e[k]
    if k == 0:
        inset = wp.min(radius, 0.5 * link_length[0])
        a = a - inset * e[0]
        b = b + inset * e[0]
    return a, b


@wp.func
def add_point_force(rhs: vec5, jx: vec5, jy: vec5, force: wp.vec2) -> vec5:
    """Add the generalized force J^T F of a force applied at a point."""
    return rhs + force[0] * jx + force[1] * jy


@wp.func
def penalty_force(depth: float, depth_rate: float, normal: wp.vec2, stiffness: float, damping: float):
    """Penalty contact F = (k_c delta + c_c delta_dot) n, never pulling (2.2)."""
    magnitude = wp.max(stiffness * depth + damping * depth_rate, 0.0)
    return magnitude * normal


@wp.func
def generalized_acceleration(
    p: WorldParams,
    g: SharedParams,
    q: vec5,
    qd: vec5,
    servo_angle: float,
    servo_rate: float,
    servo_accel: float,
):
    """Assemble and solve (M_b + M_a) qdd = rhs (2.2).

    Returns ``(qdd, head_acceleration, tether_force)``; the last is the mount's force and moment
    (F_x [N], F_y [N], M_z [N m]) at the head centre when ``g.tether_on``, else zero.
    """
    link_length = g.link_length
    link_depth = g.link_depth
    link_perimeter = g.link_perimeter
    link_radius = g.link_radius
    tank_bounds = g.tank_bounds
    obstacle_circles = g.obstacle_circles
    fin_span = g.fin_span
    angle, rate, e, front, front_cp, com_offset, column_mean, cp_mean = chain_frame(
        q, qd, servo_angle, servo_rate, link_length, p.link_mass
    )
    head_world = wp.vec2(q[0], q[1]) - com_offset

    mass = mat55()
    rhs = vec5()

    # Structural inertia, centripetal/Coriolis and prescribed-servo terms (2.2, Kane's method).
    for k in range(4):
        half = 0.5 * link_length[k]
        rel = front[k] - half * e[k]
        jx, jy, g_servo = point_jacobian(rel, k, front, column_mean)
        bias_acc = servo_accel * g_servo + front_cp[k] + rate[k] * rate[k] * half * e[k] - cp_mean
        m_k = p.link_mass[k]
        i_k = p.link_inertia[k]
        r_k = rotation_row(k)
        mass += m_k * (wp.outer(jx, jx) + wp.outer(jy, jy)) + i_k * wp.outer(r_k, r_k)
        rhs -= m_k * (bias_acc[0] * jx + bias_acc[1] * jy)
        if k >= 1:
            rhs -= i_k * servo_accel * r_k

    # Passive spring-steel joints: tau_j = -k_j phi_j - c_j phi_j_dot (2.2).
    rhs[3] = rhs[3] - p.joint_stiffness[0] * q[3] - p.joint_damping[0] * qd[3]
    rhs[4] = rhs[4] - p.joint_stiffness[1] * q[4] - p.joint_damping[1] * qd[4]

    if g.fluid_on != 0:
        rho = p.fluid_density
        beta = p.added_mass_coefficient
        for k in range(4):
            depth = link_depth[k]
            # Reactive mass per length m = (pi/4) rho h^2 beta [L60, L71].
            m_len = 0.25 * PI * rho * depth * depth * beta
            drag_n = 0.5 * rho * p.crossflow_coefficient * depth
            drag_t = 0.5 * rho * p.skin_friction_coefficient * link_perimeter[k]
            t_hat = e[k]
            n_hat = perp(t_hat)
            for gp in range(3):
                xi = float(0.0)
                wg = GAUSS_W_MID
                if gp == 0:
                    xi = -GAUSS_X
                    wg = GAUSS_W_END
                if gp == 2:
                    xi = GAUSS_X
                    wg = GAUSS_W_END
                sigma = 0.5 * link_length[k] * (1.0 + xi)
                ds = 0.5 * link_length[k] * wg
                rel = front[k] - sigma * t_hat
                jx, jy, g_servo = point_jacobian(rel, k, front, column_mean)
                v = point_velocity(jx, jy, g_servo, qd, servo_rate)
                u = wp.dot(v, t_hat)
                wn = wp.dot(v, n_hat)
                jn = n_hat[0] * jx + n_hat[1] * jy
                jt = t_hat[0] * jx + t_hat[1] * jy
                bias_acc = servo_accel * g_servo + front_cp[k] + rate[k] * rate[k] * sigma * t_hat - cp_mean
                # Reactive (Lighthill EBT, 2.2): -d/dt(m w n) = -m w_dot n + m w theta_k_dot t, with
                # w_dot = n.a - theta_k_dot u. The part in qdd is the added-mass matrix m J_n^T J_n.
                mass += (ds * m_len) * wp.outer(jn, jn)
                f_n = -m_len * (wp.dot(n_hat, bias_acc) - rate[k] * u)
                f_t = m_len * wn * rate[k]
                # Resistive (Taylor-type quadratic drag, 2.2): crossflow and skin friction.
                f_n -= drag_n * wp.abs(wn) * wn
                f_t -= drag_t * wp.abs(u) * u
                rhs += ds * (f_n * jn + f_t * jt)

        # Lighthill trailing-edge term [1/2 m w^2 t - m u w n]_TE, at the fin's trailing edge only (2.2, 2.5).
        m_te = 0.25 * PI * rho * fin_span * fin_span * beta
        t_te = e[3]
        n_te = perp(t_te)
        rel_te = front[3] - link_length[3] * t_te
        jx, jy, g_servo = point_jacobian(rel_te, 3, front, column_mean)
        v_te = point_velocity(jx, jy, g_servo, qd, servo_rate)
        u_te = wp.dot(v_te, t_te)
        w_te = wp.dot(v_te, n_te)
        rhs = add_point_force(rhs, jx, jy, 0.5 * m_te * w_te * w_te * t_te - m_te * u_te * w_te * n_te)

        # Head: form drag D = -1/2 rho C_D A_f |u0| u0 t0 and surge added mass m_x = k_1 rho V (2.2), whose
        # fluid impulse m_x u0 t0 gives F = -m_x (u0_dot t0 + u0 theta_dot n0), u0_dot = t0.a + theta_dot w0.
        t0 = e[0]
        n0 = perp(t0)
        jx, jy, g_servo = point_jacobian(wp.vec2(), 0, front, column_mean)
        v0 = point_velocity(jx, jy, g_servo, qd, servo_rate)
        u0 = wp.dot(v0, t0)
        w0 = wp.dot(v0, n0)
        drag = -0.5 * rho * p.head_drag_coefficient * g.head_frontal_area * wp.abs(u0) * u0
        rhs = add_point_force(rhs, jx, jy, drag * t0)
        m_x = p.surge_added_mass_coefficient * rho * g.head_volume
        jt0 = t0[0] * jx + t0[1] * jy
        jn0 = n0[0] * jx + n0[1] * jy
        bias0 = servo_accel * g_servo - cp_mean
        mass += m_x * wp.outer(jt0, jt0)
        rhs -= m_x * (wp.dot(t0, bias0) + rate[0] * w0) * jt0 + m_x * u0 * rate[0] * jn0

    # Penalty contact of the link capsules with the tank walls and the obstacle circles (2.2).
    obstacle_count = obstacle_circles.shape[0]
    if g.walls_on != 0 or obstacle_count > 0:
        k_c = p.contact_stiffness
        c_c = p.contact_damping
        for k in range(4):
            radius = link_radius[k]
            seg_a, seg_b = capsule_segment(k, front, e, link_length, radius)
            if g.walls_on != 0:
                for end in range(2):
                    rel = seg_a
                    if end == 1:
                        rel = seg_b
                    pos = head_world + rel
                    for wall in range(4):
                        normal = wp.vec2(1.0, 0.0)
                        gap = pos[0] - tank_bounds[0]
                        if wall == 1:
                            normal = wp.vec2(-1.0, 0.0)
                            gap = tank_bounds[1] - pos[0]
                        if wall == 2:
                            normal = wp.vec2(0.0, 1.0)
                            gap = pos[1] - tank_bounds[2]
                        if wall == 3:
                            normal = wp.vec2(0.0, -1.0)
                            gap = tank_bounds[3] - pos[1]
                        penetration = radius - gap
                        if penetration > 0.0:
                            jx, jy, g_servo = point_jacobian(rel, k, front, column_mean)
                            v = point_velocity(jx, jy, g_servo, qd, servo_rate)
                            force = penalty_force(penetration, -wp.dot(v, normal), normal, k_c, c_c)
                            rhs = add_point_force(rhs, jx, jy, force)
            for o in range(obstacle_count):
                circle = obstacle_circles[o]
                centre = wp.vec2(circle[0], circle[1]) - head_world
                axis = seg_b - seg_a
                s = wp.clamp(wp.dot(centre - seg_a, axis) / wp.max(wp.dot(axis, axis), 1.0e-12), 0.0, 1.0)
                rel = seg_a + s * axis
                offset = rel - centre
                dist = wp.length(offset)
                penetration = circle[2] + radius - dist
                if penetration > 0.0 and dist > 1.0e-9:
                    normal = offset / dist
                    jx, jy, g_servo = point_jacobian(rel, k, front, column_mean)
                    v = point_velocity(jx, jy, g_servo, qd, servo_rate)
                    force = penalty_force(penetration, -wp.dot(v, normal), normal, k_c, c_c)
                    rhs = add_point_force(rhs, jx, jy, force)

    qdd = cholesky_solve(mass, rhs)

    # Acceleration of the head centre (the IMU): J qdd + servo and centripetal terms.
    jx, jy, g_servo = point_jacobian(wp.vec2(), 0, front, column_mean)
    tether_force = wp.vec3()
    if g.tether_on != 0:
        # Rigid mount at the head centre (tethered fish, models.md 2.4.4): the constraints C qdd + b = 0 hold
        # the head's acceleration and angular acceleration at zero, C = (J_x; J_y; r_0), b = (head_bias; 0).
        # With the mount's force and moment lambda, M qdd = rhs + C^T lambda, so
        # lambda = -(C M^-1 C^T)^-1 (C qdd_free + b) and qdd = qdd_free + M^-1 C^T lambda.
        head_bias = servo_accel * g_servo - cp_mean
        r0 = rotation_row(0)
        mx = cholesky_solve(mass, jx)
        my = cholesky_solve(mass, jy)
        mr = cholesky_solve(mass, r0)
        schur = wp.mat33(
            wp.dot(jx, mx),
            wp.dot(jx, my),
            wp.dot(jx, mr),
            wp.dot(jy, mx),
            wp.dot(jy, my),
            wp.dot(jy, mr),
            wp.dot(r0, mx),
            wp.dot(r0, my),
            wp.dot(r0, mr),
        )
        residual = wp.vec3(wp.dot(jx, qdd) + head_bias[0], wp.dot(jy, qdd) + head_bias[1], qdd[2])
        tether_force = -(wp.inverse(schur) * residual)
        qdd = qdd + tether_force[0] * mx + tether_force[1] * my + tether_force[2] * mr
    head_acceleration = wp.vec2(wp.dot(jx, qdd), wp.dot(jy, qdd)) + servo_accel * g_servo - cp_mean
    return qdd, head_acceleration, tether_force


@wp.kernel
def integrate_fish(
    # Model:
    link_length: wp.array(dtype=float),
    link_depth: wp.array(dtype=float),
    link_perimeter: wp.array(dtype=float),
    link_radius: wp.array(dtype=float),
    link_mass: wp.array2d(dtype=float),
    link_inertia: wp.array2d(dtype=float),
    joint_stiffness: wp.array2d(dtype=float),
    joint_damping: wp.array2d(dtype=float),
    servo_time_constant: wp.array(dtype=float),
    servo_rate_limit: wp.array(dtype=float),
    fluid_density: wp.array(dtype=float),
    added_mass_coefficient: wp.array(dtype=float),
    crossflow_coefficient: wp.array(dtype=float),
    skin_friction_coefficient: wp.array(dtype=float),
    head_drag_coefficient: wp.array(dtype=float),
    surge_added_mass_coefficient: wp.array(dtype=float),
    contact_stiffness: wp.array(dtype=float),
    contact_damping: wp.array(dtype=float),
    tank_bounds: wp.array(dtype=float),
    obstacle_circles: wp.array(dtype=wp.vec3),
    fin_span: float,
    head_volume: float,
    head_frontal_area: float,
    fluid_on: int,
    walls_on: int,
    tether_on: int,
    # State and control in:
    joint_q_in: wp.array(dtype=vec5),
    joint_qd_in: wp.array(dtype=vec5),
    servo_angle_in: wp.array(dtype=float),
    servo_rate_in: wp.array(dtype=float),
    oscillator_phase_in: wp.array(dtype=float),
    amplitude_in: wp.array(dtype=float),
    frequency_in: wp.array(dtype=float),
    bias_in: wp.array(dtype=float),
    dt: float,
    substep_count: int,
    # State out:
    joint_q_out: wp.array(dtype=vec5),
    joint_qd_out: wp.array(dtype=vec5),
    servo_angle_out: wp.array(dtype=float),
    servo_rate_out: wp.array(dtype=float),
    oscillator_phase_out: wp.array(dtype=float),
    head_acceleration_out: wp.array(dtype=wp.vec2),
    tether_force_out: wp.array(dtype=wp.vec3),
):
    """Advance each world by ``substep_count`` RK4 steps of size ``dt`` (one thread per world)."""
    w = wp.tid()
    p = WorldParams()
    pm = w % link_mass.shape[0]
    pi_ = w % link_inertia.shape[0]
    pk = w % joint_stiffness.shape[0]
    pc = w % joint_damping.shape[0]
    p.link_mass = wp.vec4(link_mass[pm, 0], link_mass[pm, 1], link_mass[pm, 2], link_mass[pm, 3])
    p.link_inertia = wp.vec4(link_inertia[pi_, 0], link_inertia[pi_, 1], link_inertia[pi_, 2], link_inertia[pi_, 3])
    p.joint_stiffness = wp.vec2(joint_stiffness[pk, 0], joint_stiffness[pk, 1])
    p.joint_damping = wp.vec2(joint_damping[pc, 0], joint_damping[pc, 1])
    p.fluid_density = fluid_density[w % fluid_density.shape[0]]
    p.added_mass_coefficient = added_mass_coefficient[w % added_mass_coefficient.shape[0]]
    p.crossflow_coefficient = crossflow_coefficient[w % crossflow_coefficient.shape[0]]
    p.skin_friction_coefficient = skin_friction_coefficient[w % skin_friction_coefficient.shape[0]]
    p.head_drag_coefficient = head_drag_coefficient[w % head_drag_coefficient.shape[0]]
    p.surge_added_mass_coefficient = surge_added_mass_coefficient[w % surge_added_mass_coefficient.shape[0]]
    p.contact_stiffness = contact_stiffness[w % contact_stiffness.shape[0]]
    p.contact_damping = contact_damping[w % contact_damping.shape[0]]
    g = SharedParams()
    g.link_length = link_length
    g.link_depth = link_depth
    g.link_perimeter = link_perimeter
    g.link_radius = link_radius
    g.tank_bounds = tank_bounds
    g.obstacle_circles = obstacle_circles
    g.fin_span = fin_span
    g.head_volume = head_volume
    g.head_frontal_area = head_frontal_area
    g.fluid_on = fluid_on
    g.walls_on = walls_on
    g.tether_on = tether_on
    tau = servo_time_constant[w % servo_time_constant.shape[0]]
    rate_max = servo_rate_limit[w % servo_rate_limit.shape[0]]

    amplitude = amplitude_in[w]
    frequency = frequency_in[w]
    bias = bias_in[w]

    q = joint_q_in[w]
    qd = joint_qd_in[w]
    servo_angle = servo_angle_in[w]
    servo_rate = servo_rate_in[w]
    phase = oscillator_phase_in[w]
    head_acceleration = wp.vec2()
    tether_impulse = wp.vec3()
    half_dt = 0.5 * dt

    for _step in range(substep_count):
        # Oscillator (2.1): psi_dot = 2 pi f, so the command never jumps when f changes.
        phase = phase + TWO_PI * frequency * dt
        if phase >= TWO_PI:
            phase = phase - TWO_PI
        command = bias + amplitude * wp.sin(phase)
        # Servo (2.1): first-order lag tau_s phi_0_dot = phi_cmd - phi_0, trapezoidal in time (A-stable),
        # speed capped by the rate limit. The rate varies linearly inside the step (constant acceleration).
        new_rate = (command - servo_angle - half_dt * servo_rate) / (tau + half_dt)
        new_rate = wp.clamp(new_rate, -rate_max, rate_max)
        servo_accel = (new_rate - servo_rate) / dt
        servo_mid = servo_angle + half_dt * servo_rate + 0.125 * dt * dt * servo_accel
        rate_mid = servo_rate + half_dt * servo_accel
        servo_end = servo_angle + half_dt * (servo_rate + new_rate)

        # Classical RK4 on (q, qd) with the servo's prescribed quadratic motion inside the step.
        a1, h1, f1 = generalized_acceleration(p, g, q, qd, servo_angle, servo_rate, servo_accel)
        qd2 = qd + half_dt * a1
        a2, h2, f2 = generalized_acceleration(p, g, q + half_dt * qd, qd2, servo_mid, rate_mid, servo_accel)
        qd3 = qd + half_dt * a2
        a3, h3, f3 = generalized_acceleration(p, g, q + half_dt * qd2, qd3, servo_mid, rate_mid, servo_accel)
        qd4 = qd + dt * a3
        a4, h4, f4 = generalized_acceleration(p, g, q + dt * qd3, qd4, servo_end, new_rate, servo_accel)
        sixth = dt / 6.0
        q = q + sixth * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4)
        qd = qd + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        # The IMU sees the mean acceleration over the step (RK4 weights).
        head_acceleration = (h1 + 2.0 * h2 + 2.0 * h3 + h4) / 6.0
        # The mount's impulse over the step, with the weights that advance the velocities.
        tether_impulse = tether_impulse + sixth * (f1 + 2.0 * f2 + 2.0 * f3 + f4)
        servo_angle = servo_end
        servo_rate = new_rate

    joint_q_out[w] = q
    joint_qd_out[w] = qd
    servo_angle_out[w] = servo_angle
    servo_rate_out[w] = servo_rate
    oscillator_phase_out[w] = phase
    head_acceleration_out[w] = head_acceleration
    tether_force_out[w] = tether_impulse / (dt * float(substep_count))


@wp.kernel
def evaluate_body(
    # Model:
    link_length: wp.array(dtype=float),
    link_mass: wp.array2d(dtype=float),
    # State in:
    joint_q_in: wp.array(dtype=vec5),
    joint_qd_in: wp.array(dtype=vec5),
    servo_angle_in: wp.array(dtype=float),
    servo_rate_in: wp.array(dtype=float),
    # Out:
    body_point_out: wp.array2d(dtype=wp.vec2),
    link_centroid_out: wp.array2d(dtype=wp.vec2),
    link_velocity_out: wp.array2d(dtype=wp.vec2),
    link_angle_out: wp.array2d(dtype=float),
    link_rate_out: wp.array2d(dtype=float),
):
    """World-frame points of the chain (nose, three joints, trailing edge), link centroids and velocities."""
    w = wp.tid()
    pm = w % link_mass.shape[0]
    masses = wp.vec4(link_mass[pm, 0], link_mass[pm, 1], link_mass[pm, 2], link_mass[pm, 3])
    q = joint_q_in[w]
    qd = joint_qd_in[w]
    servo_angle = servo_angle_in[w]
    servo_rate = servo_rate_in[w]
    angle, rate, e, front, front_cp, com_offset, column_mean, cp_mean = chain_frame(
        q, qd, servo_angle, servo_rate, link_length, masses
    )
    head_world = wp.vec2(q[0], q[1]) - com_offset
    for k in range(4):
        body_point_out[w, k] = head_world + front[k]
        rel = front[k] - 0.5 * link_length[k] * e[k]
        link_centroid_out[w, k] = head_world + rel
        jx, jy, g_servo = point_jacobian(rel, k, front, column_mean)
        link_velocity_out[w, k] = point_velocity(jx, jy, g_servo, qd, servo_rate)
        link_angle_out[w, k] = angle[k]
        link_rate_out[w, k] = rate[k]
    body_point_out[w, 4] = head_world + front[3] - link_length[3] * e[3]
