//! Spatial algebra on fixed-size types (Featherstone's 6-D vectors, split into their linear and
//! angular 3-D halves so nothing is ever allocated and no 6x6 product is wasted on known zeros).
//!
//! Conventions follow Pinocchio: a motion is `(v, w)` (linear, angular), a force is `(f, n)`
//! (force, moment), both expressed in some body frame about that frame's origin. An [`Se3`]
//! `aMb` maps coordinates in frame `b` to frame `a`: `x_a = R x_b + p`.
use nalgebra::{Matrix3, Matrix4, Matrix6, Rotation3, Vector3, Vector6};

/// 3-vector of `f64`.
pub type Vec3 = Vector3<f64>;
/// 3x3 matrix of `f64`.
pub type Mat3 = Matrix3<f64>;

/// `R^T x` without forming the transpose.
#[inline(always)]
pub(crate) fn rt_mul(r: &Mat3, x: &Vec3) -> Vec3 {
    Vec3::new(
        r[(0, 0)] * x.x + r[(1, 0)] * x.y + r[(2, 0)] * x.z,
        r[(0, 1)] * x.x + r[(1, 1)] * x.y + r[(2, 1)] * x.z,
        r[(0, 2)] * x.x + r[(1, 2)] * x.y + r[(2, 2)] * x.z,
    )
}

/// `R x`, written out so it inlines into straight-line code.
#[inline(always)]
pub(crate) fn r_mul(r: &Mat3, x: &Vec3) -> Vec3 {
    Vec3::new(
        r[(0, 0)] * x.x + r[(0, 1)] * x.y + r[(0, 2)] * x.z,
        r[(1, 0)] * x.x + r[(1, 1)] * x.y + r[(1, 2)] * x.z,
        r[(2, 0)] * x.x + r[(2, 1)] * x.y + r[(2, 2)] * x.z,
    )
}

#[inline(always)]
fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    Vec3::new(
        a.y * b.z - a.z * b.y,
        a.z * b.x - a.x * b.z,
        a.x * b.y - a.y * b.x,
    )
}

/// `A B` for 3x3 matrices, written out (nalgebra's generic product does not fully unroll).
#[inline(always)]
pub(crate) fn mat3_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let a = a.as_slice();
    let b = b.as_slice();
    // Column-major: element (i, j) is at [i + 3 j].
    let mut out = [0.0; 9];
    for j in 0..3 {
        let (b0, b1, b2) = (b[3 * j], b[3 * j + 1], b[3 * j + 2]);
        for i in 0..3 {
            out[i + 3 * j] = a[i] * b0 + a[i + 3] * b1 + a[i + 6] * b2;
        }
    }
    Mat3::from_column_slice(&out)
}

/// `[x]_x`, the matrix with `[x]_x y = x × y`.
#[inline(always)]
pub fn skew(x: &Vec3) -> Mat3 {
    Mat3::new(0.0, -x.z, x.y, x.z, 0.0, -x.x, -x.y, x.x, 0.0)
}

/// `R M R^T` for symmetric `M`, computing only the upper triangle.
#[inline(always)]
fn rotate_sym(r: &Mat3, m: &Mat3) -> Mat3 {
    let rm = mat3_mul(r, m);
    let mut out = Mat3::zeros();
    for i in 0..3 {
        for j in i..3 {
            let v = rm[(i, 0)] * r[(j, 0)] + rm[(i, 1)] * r[(j, 1)] + rm[(i, 2)] * r[(j, 2)];
            out[(i, j)] = v;
            out[(j, i)] = v;
        }
    }
    out
}

/// A rigid transform `aMb`: rotation `R` and translation `p`, `x_a = R x_b + p`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Se3 {
    /// Rotation matrix (orthonormal, det +1).
    pub rotation: Mat3,
    /// Translation: the origin of `b` expressed in `a`.
    pub translation: Vec3,
}

impl Default for Se3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Se3 {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }
    }

    /// A transform from rotation and translation.
    pub fn new(rotation: Mat3, translation: Vec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// A URDF `<origin xyz rpy>`: `R = Rz(yaw) Ry(pitch) Rx(roll)`, `p = xyz`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        let r = Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        Self {
            rotation: *r.matrix(),
            translation: Vec3::new(xyz[0], xyz[1], xyz[2]),
        }
    }

    /// Composition `aMc = aMb * bMc`: `(R1 R2, R1 p2 + p1)`.
    #[inline(always)]
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3 {
            rotation: mat3_mul(&self.rotation, &other.rotation),
            translation: r_mul(&self.rotation, &other.translation) + self.translation,
        }
    }

    /// Inverse `bMa = (R^T, -R^T p)`.
    pub fn inverse(&self) -> Se3 {
        Se3 {
            rotation: self.rotation.transpose(),
            translation: -rt_mul(&self.rotation, &self.translation),
        }
    }

    /// A point given in `b`, expressed in `a`: `R x + p`.
    #[inline(always)]
    pub fn act_point(&self, x: &Vec3) -> Vec3 {
        r_mul(&self.rotation, x) + self.translation
    }

    /// A motion given in `b`, expressed in `a`: `w_a = R w`, `v_a = R v + p × R w`.
    #[inline(always)]
    pub fn act_motion(&self, m: &Motion) -> Motion {
        let w = r_mul(&self.rotation, &m.angular);
        let v = r_mul(&self.rotation, &m.linear) + cross(&self.translation, &w);
        Motion {
            linear: v,
            angular: w,
        }
    }

    /// A motion given in `a`, expressed in `b`: `w_b = R^T w`, `v_b = R^T (v - p × w)`.
    #[inline(always)]
    pub fn act_inv_motion(&self, m: &Motion) -> Motion {
        Motion {
            linear: rt_mul(
                &self.rotation,
                &(m.linear - cross(&self.translation, &m.angular)),
            ),
            angular: rt_mul(&self.rotation, &m.angular),
        }
    }

    /// A force given in `b`, expressed in `a`: `f_a = R f`, `n_a = R n + p × R f`.
    #[inline(always)]
    pub fn act_force(&self, f: &Force) -> Force {
        let lin = r_mul(&self.rotation, &f.linear);
        Force {
            angular: r_mul(&self.rotation, &f.angular) + cross(&self.translation, &lin),
            linear: lin,
        }
    }

    /// A rigid-body inertia given in `b`, expressed in `a` (mass unchanged, first moment and
    /// rotational inertia rotated, then shifted to the new origin by the parallel-axis rule):
    /// `h_a = R h + m p`,
    /// `I_a = R I R^T - ([R h]_x [p]_x + [p]_x [R h]_x) - m [p]_x^2`.
    #[inline(always)]
    pub fn act_inertia(&self, y: &Inertia) -> Inertia {
        let r = &self.rotation;
        let rh = r_mul(r, &y.first_moment);
        let p = &self.translation;
        let m = y.mass;
        // With u = R h + m/2 p the shift -([Rh]x[p]x + [p]x[Rh]x) - m [p]x^2 is
        // -(p u^T + u p^T) + 2 (p . u) I; only the upper triangle is computed.
        let u = rh + p * (0.5 * m);
        let d = 2.0 * p.dot(&u);
        let ri = mat3_mul(r, &y.rotational);
        let mut rot = Mat3::zeros();
        for i in 0..3 {
            for j in i..3 {
                let mut v =
                    ri[(i, 0)] * r[(j, 0)] + ri[(i, 1)] * r[(j, 1)] + ri[(i, 2)] * r[(j, 2)]
                        - (p[i] * u[j] + u[i] * p[j]);
                if i == j {
                    v += d;
                }
                rot[(i, j)] = v;
                rot[(j, i)] = v;
            }
        }
        Inertia {
            mass: m,
            first_moment: rh + p * m,
            rotational: rot,
        }
    }

    /// An articulated-body inertia given in `b`, expressed in `a`: `X^* Y X^-1` with the motion
    /// transform `X` of this `Se3`. Blockwise, with `P = [p]_x` and `Y = [[A, B], [B^T, C]]`
    /// rotated first: `A' = A`, `B' = B - A P`, `C' = C + P B' - B^T P`.
    #[inline(always)]
    pub fn act_articulated(&self, y: &ArticulatedInertia) -> ArticulatedInertia {
        let r = &self.rotation;
        let a = rotate_sym(r, &y.a);
        let b = mat3_mul(&mat3_mul(r, &y.b), &r.transpose());
        let c = rotate_sym(r, &y.c);
        let pm = skew(&self.translation);
        let b2 = b - a * pm;
        let mut c2 = c + pm * b2 - b.transpose() * pm;
        // Symmetric by construction; enforce it so rounding cannot drift over long chains.
        for i in 0..3 {
            for j in (i + 1)..3 {
                let v = 0.5 * (c2[(i, j)] + c2[(j, i)]);
                c2[(i, j)] = v;
                c2[(j, i)] = v;
            }
        }
        ArticulatedInertia { a, b: b2, c: c2 }
    }

    /// The 4x4 homogeneous matrix `[[R, p], [0, 1]]`.
    pub fn to_homogeneous(&self) -> Matrix4<f64> {
        let mut h = Matrix4::identity();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        h.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        h
    }
}

/// A spatial motion vector (twist or spatial acceleration): linear part `v` at the frame origin
/// and angular part `w`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Motion {
    /// Linear velocity of the point at the frame origin.
    pub linear: Vec3,
    /// Angular velocity.
    pub angular: Vec3,
}

impl Motion {
    /// The zero motion.
    #[inline(always)]
    pub fn zero() -> Self {
        Self {
            linear: Vec3::zeros(),
            angular: Vec3::zeros(),
        }
    }

    /// Spatial cross product of motions: `(v, w) × (u, o) = (w × u + v × o, w × o)`.
    #[inline(always)]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            linear: cross(&self.angular, &m.linear) + cross(&self.linear, &m.angular),
            angular: cross(&self.angular, &m.angular),
        }
    }

    /// Spatial cross product of a motion with a force: `(v, w) ×* (f, n) = (w × f, w × n + v × f)`.
    #[inline(always)]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            linear: cross(&self.angular, &f.linear),
            angular: cross(&self.angular, &f.angular) + cross(&self.linear, &f.linear),
        }
    }

    /// Sum of two motions.
    #[inline(always)]
    pub fn add(&self, m: &Motion) -> Motion {
        Motion {
            linear: self.linear + m.linear,
            angular: self.angular + m.angular,
        }
    }

    /// Power (reciprocal product) with a force: `v . f + w . n`.
    #[inline(always)]
    pub fn dot(&self, f: &Force) -> f64 {
        self.linear.dot(&f.linear) + self.angular.dot(&f.angular)
    }

    /// As a 6-vector `(v, w)`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.linear.x,
            self.linear.y,
            self.linear.z,
            self.angular.x,
            self.angular.y,
            self.angular.z,
        )
    }
}

/// A spatial force vector (wrench): force `f` and moment `n` about the frame origin.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Force {
    /// Force.
    pub linear: Vec3,
    /// Moment about the frame origin.
    pub angular: Vec3,
}

impl Force {
    /// The zero force.
    #[inline(always)]
    pub fn zero() -> Self {
        Self {
            linear: Vec3::zeros(),
            angular: Vec3::zeros(),
        }
    }

    /// Sum of two forces.
    #[inline(always)]
    pub fn add(&self, f: &Force) -> Force {
        Force {
            linear: self.linear + f.linear,
            angular: self.angular + f.angular,
        }
    }

    /// As a 6-vector `(f, n)`.
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.linear.x,
            self.linear.y,
            self.linear.z,
            self.angular.x,
            self.angular.y,
            self.angular.z,
        )
    }
}

/// A rigid-body spatial inertia in the linear parametrisation: mass `m`, first moment
/// `h = m c` (with `c` the centre of mass) and rotational inertia `I_O` about the frame origin,
/// `I_O = I_C - m [c]_x^2`. Inertias of bodies fixed together add component by component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia {
    /// Mass.
    pub mass: f64,
    /// First moment of mass `h = m c`.
    pub first_moment: Vec3,
    /// Rotational inertia about the frame origin (symmetric).
    pub rotational: Mat3,
}

impl Default for Inertia {
    fn default() -> Self {
        Self::zero()
    }
}

impl Inertia {
    /// No mass at all.
    pub fn zero() -> Self {
        Self {
            mass: 0.0,
            first_moment: Vec3::zeros(),
            rotational: Mat3::zeros(),
        }
    }

    /// From mass, centre of mass `c` and rotational inertia `I_C` about the centre of mass:
    /// `h = m c`, `I_O = I_C - m [c]_x^2`.
    pub fn from_com(mass: f64, com: Vec3, inertia_at_com: Mat3) -> Self {
        let s = skew(&com);
        Self {
            mass,
            first_moment: com * mass,
            rotational: inertia_at_com - s * s * mass,
        }
    }

    /// Centre of mass `c = h / m` (the origin when massless).
    pub fn com(&self) -> Vec3 {
        if self.mass > 0.0 {
            self.first_moment / self.mass
        } else {
            Vec3::zeros()
        }
    }

    /// Rotational inertia about the centre of mass `I_C = I_O + m [c]_x^2`.
    pub fn inertia_at_com(&self) -> Mat3 {
        let s = skew(&self.com());
        self.rotational + s * s * self.mass
    }

    /// Momentum of a motion: `f = m v - h × w`, `n = I_O w + h × v`.
    #[inline(always)]
    pub fn mul_motion(&self, m: &Motion) -> Force {
        Force {
            linear: m.linear * self.mass - cross(&self.first_moment, &m.angular),
            angular: r_mul(&self.rotational, &m.angular) + cross(&self.first_moment, &m.linear),
        }
    }

    /// Sum of two inertias expressed in the same frame.
    #[inline(always)]
    pub fn add(&self, o: &Inertia) -> Inertia {
        Inertia {
            mass: self.mass + o.mass,
            first_moment: self.first_moment + o.first_moment,
            rotational: self.rotational + o.rotational,
        }
    }

    /// The 6x6 matrix `[[m I, -[h]_x], [[h]_x, I_O]]` acting on `(v, w)`.
    pub fn to_matrix(&self) -> Matrix6<f64> {
        ArticulatedInertia::from(*self).to_matrix()
    }
}

/// A symmetric 6x6 (articulated-body) inertia `[[A, B], [B^T, C]]` acting on `(v, w)`:
/// `f = A v + B w`, `n = B^T v + C w`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArticulatedInertia {
    /// Linear-linear block (symmetric).
    pub a: Mat3,
    /// Linear-angular block.
    pub b: Mat3,
    /// Angular-angular block (symmetric).
    pub c: Mat3,
}

impl Default for ArticulatedInertia {
    fn default() -> Self {
        Self {
            a: Mat3::zeros(),
            b: Mat3::zeros(),
            c: Mat3::zeros(),
        }
    }
}

impl From<Inertia> for ArticulatedInertia {
    fn from(y: Inertia) -> Self {
        Self {
            a: Mat3::identity() * y.mass,
            b: -skew(&y.first_moment),
            c: y.rotational,
        }
    }
}

impl ArticulatedInertia {
    /// `Y m`.
    #[inline(always)]
    pub fn mul_motion(&self, m: &Motion) -> Force {
        Force {
            linear: r_mul(&self.a, &m.linear) + r_mul(&self.b, &m.angular),
            angular: rt_mul(&self.b, &m.linear) + r_mul(&self.c, &m.angular),
        }
    }

    /// `Y - U U^T / d` for a force-like `U = (u_f, u_n)`.
    #[inline(always)]
    pub(crate) fn sub_rank_one(&self, u: &Force, d_inv: f64) -> ArticulatedInertia {
        let uf = u.linear * d_inv;
        let un = u.angular * d_inv;
        ArticulatedInertia {
            a: self.a - uf * u.linear.transpose(),
            b: self.b - uf * u.angular.transpose(),
            c: self.c - un * u.angular.transpose(),
        }
    }

    /// Sum of two inertias in the same frame.
    #[inline(always)]
    pub fn add_assign(&mut self, o: &ArticulatedInertia) {
        self.a += o.a;
        self.b += o.b;
        self.c += o.c;
    }

    /// The full 6x6 matrix.
    pub fn to_matrix(&self) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.a);
        m.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.b);
        m.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&self.b.transpose());
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.c);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motion_matrix(x: &Se3) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&x.rotation);
        m.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(skew(&x.translation) * x.rotation));
        m.fixed_view_mut::<3, 3>(3, 3).copy_from(&x.rotation);
        m
    }

    fn sample() -> (Se3, Inertia, Motion) {
        let x = Se3::from_xyz_rpy([0.3, -0.2, 0.5], [0.4, -1.1, 2.0]);
        let ic = Mat3::new(0.3, 0.01, -0.02, 0.01, 0.25, 0.03, -0.02, 0.03, 0.2);
        let y = Inertia::from_com(2.5, Vec3::new(0.1, -0.05, 0.2), ic);
        let m = Motion {
            linear: Vec3::new(0.7, -0.3, 1.2),
            angular: Vec3::new(-0.4, 0.9, 0.25),
        };
        (x, y, m)
    }

    #[test]
    fn transforms_match_6x6_matrices() {
        let (x, y, m) = sample();
        let xm = motion_matrix(&x);
        let xf = xm.try_inverse().unwrap().transpose();
        let v = m.to_vector();
        assert!((x.act_motion(&m).to_vector() - xm * v).norm() < 1e-14);
        assert!((x.act_inv_motion(&m).to_vector() - xm.try_inverse().unwrap() * v).norm() < 1e-14);
        let f = y.mul_motion(&m);
        assert!((f.to_vector() - y.to_matrix() * v).norm() < 1e-14);
        assert!((x.act_force(&f).to_vector() - xf * f.to_vector()).norm() < 1e-14);
        let yx = xf * y.to_matrix() * xm.try_inverse().unwrap();
        assert!((x.act_inertia(&y).to_matrix() - yx).norm() < 1e-13);
        let ya = ArticulatedInertia::from(y);
        assert!((x.act_articulated(&ya).to_matrix() - yx).norm() < 1e-13);
        // The spatial cross products are the derivatives of the transforms.
        let crm = m.cross_motion(&Motion {
            linear: Vec3::new(1.0, 2.0, 3.0),
            angular: Vec3::new(-1.0, 0.5, 0.2),
        });
        let mut mx = Matrix6::zeros();
        mx.fixed_view_mut::<3, 3>(0, 0).copy_from(&skew(&m.angular));
        mx.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(&m.linear));
        mx.fixed_view_mut::<3, 3>(3, 3).copy_from(&skew(&m.angular));
        let u = Vector6::new(1.0, 2.0, 3.0, -1.0, 0.5, 0.2);
        assert!((crm.to_vector() - mx * u).norm() < 1e-14);
        let fx = -mx.transpose();
        let cf = m.cross_force(&f);
        assert!((cf.to_vector() - fx * f.to_vector()).norm() < 1e-14);
    }

    #[test]
    fn inertia_round_trip() {
        let (_, y, _) = sample();
        assert!((y.com() - Vec3::new(0.1, -0.05, 0.2)).norm() < 1e-15);
        let ic = Mat3::new(0.3, 0.01, -0.02, 0.01, 0.25, 0.03, -0.02, 0.03, 0.2);
        assert!((y.inertia_at_com() - ic).norm() < 1e-15);
    }
}
