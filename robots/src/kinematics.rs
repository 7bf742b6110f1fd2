//! Serial-chain kinematics from URDF: forward kinematics, the geometric Jacobian and a damped
//! least-squares IK with joint limits.
//!
//! Written on nalgebra rather than taken from `k`: `k` 0.32 pins nalgebra 0.30 and urdf-rs 0.9,
//! which would put two nalgebras in the graph (see DEPENDENCIES.md).
//!
//! URDF semantics: `T_joint = Trans(xyz) * Rz(yaw) * Ry(pitch) * Rx(roll) * Motion(axis, q)`.

use nalgebra::{DMatrix, DVector, Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::{Error, Result};

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointKind {
    /// Rigid.
    Fixed,
    /// Rotation about the axis, within limits (radians).
    Revolute,
    /// Rotation about the axis, unlimited.
    Continuous,
    /// Translation along the axis, within limits (metres).
    Prismatic,
}

/// One joint of a chain.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// Joint name from the URDF.
    pub name: String,
    /// How it moves.
    pub kind: JointKind,
    /// Pose of the joint frame in the parent link frame.
    pub parent_from_joint: Isometry3<f64>,
    /// Unit axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower and upper limit (radians or metres); infinite for continuous joints.
    pub limits: (f64, f64),
}

impl ChainJoint {
    fn motion(&self, q: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Fixed => Isometry3::identity(),
            JointKind::Revolute | JointKind::Continuous => {
                Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&self.axis, q))
            }
            JointKind::Prismatic => {
                Isometry3::from_parts(Translation3::from(self.axis.into_inner() * q), UnitQuaternion::identity())
            }
        }
    }

    /// Whether the joint moves.
    pub fn is_movable(&self) -> bool {
        self.kind != JointKind::Fixed
    }
}

/// A serial chain from a base link to a tip link.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// Base link name.
    pub base_link: String,
    /// Tip link name.
    pub tip_link: String,
    /// Joints from the base to the tip, fixed ones included.
    pub joints: Vec<ChainJoint>,
}

fn origin(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let (x, y, z) = (pose.xyz[0], pose.xyz[1], pose.xyz[2]);
    let (roll, pitch, yaw) = (pose.rpy[0], pose.rpy[1], pose.rpy[2]);
    // nalgebra's from_euler_angles(roll, pitch, yaw) is Rz(yaw) * Ry(pitch) * Rx(roll), as URDF.
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

/// The root link of a URDF (the one that is no joint's child) and its leaf links (those that are
/// no joint's parent): where chains can start and end.
pub fn urdf_root_and_leaves(urdf: &str) -> Result<(String, Vec<String>)> {
    let robot = urdf_rs::read_from_string(urdf).map_err(|e| Error::Urdf(e.to_string()))?;
    let is_child = |l: &str| robot.joints.iter().any(|j| j.child.link == l);
    let is_parent = |l: &str| robot.joints.iter().any(|j| j.parent.link == l);
    let roots: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).filter(|l| !is_child(l)).collect();
    let [root] = roots[..] else {
        return Err(Error::Urdf(format!(
            "robot {:?} has {} root links, one expected: {roots:?}",
            robot.name,
            roots.len()
        )));
    };
    let leaves = robot.links.iter().map(|l| l.name.clone()).filter(|l| !is_parent(l)).collect();
    Ok((root.to_string(), leaves))
}

impl Chain {
    /// Parses URDF text and extracts the chain from `base_link` to `tip_link`.
    pub fn from_urdf_str(urdf: &str, base_link: &str, tip_link: &str) -> Result<Self> {
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| Error::Urdf(e.to_string()))?;
        Self::from_robot(&robot, base_link, tip_link)
    }

    /// Reads a URDF file and extracts the chain from `base_link` to `tip_link`.
    pub fn from_urdf_file(path: &std::path::Path, base_link: &str, tip_link: &str) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| Error::Urdf(format!("cannot read {}: {e}", path.display())))?;
        Self::from_urdf_str(&text, base_link, tip_link)
    }

    fn from_robot(robot: &urdf_rs::Robot, base_link: &str, tip_link: &str) -> Result<Self> {
        let known = |l: &str| robot.links.iter().any(|k| k.name == l);
        for l in [base_link, tip_link] {
            if !known(l) {
                return Err(Error::Urdf(format!("no link named {l:?} in robot {:?}", robot.name)));
            }
        }
        let mut joints = Vec::new();
        let mut link = tip_link.to_string();
        while link != base_link {
            let j = robot.joints.iter().find(|j| j.child.link == link).ok_or_else(|| {
                Error::Urdf(format!("{tip_link:?} does not descend from {base_link:?}: {link:?} has no parent joint"))
            })?;
            if joints.len() > robot.joints.len() {
                return Err(Error::Urdf("the joint tree has a cycle".into()));
            }
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(Error::Urdf(format!(
                        "joint {:?} is {other:?}, which a serial chain cannot use",
                        j.name
                    )));
                }
            };
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            let axis =
                Unit::try_new(axis, 1e-12).ok_or_else(|| Error::Urdf(format!("joint {:?} has a zero axis", j.name)))?;
            let limits = match kind {
                JointKind::Continuous | JointKind::Fixed => (f64::NEG_INFINITY, f64::INFINITY),
                _ => (j.limit.lower, j.limit.upper),
            };
            if limits.0.is_nan() || limits.1.is_nan() || limits.0 > limits.1 {
                return Err(Error::Urdf(format!(
                    "joint {:?} has limits [{}, {}]: they must be numbers with the lower not above the upper",
                    j.name, limits.0, limits.1
                )));
            }
            if !(j.origin.xyz.iter().chain(j.origin.rpy.iter()).all(|v| v.is_finite())) {
                return Err(Error::Urdf(format!("joint {:?} has an origin that is not finite", j.name)));
            }
            joints.push(ChainJoint { name: j.name.clone(), kind, parent_from_joint: origin(&j.origin), axis, limits });
            link.clone_from(&j.parent.link);
        }
        joints.reverse();
        Ok(Self { base_link: base_link.into(), tip_link: tip_link.into(), joints })
    }

    /// Names of the movable joints, base to tip: the order of joint vectors.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().filter(|j| j.is_movable()).map(|j| j.name.as_str()).collect()
    }

    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.joints.iter().filter(|j| j.is_movable()).count()
    }

    fn check_len(&self, q: &[f64]) -> Result<()> {
        if q.len() == self.dof() {
            Ok(())
        } else {
            Err(Error::Kinematics(format!("{} joint values given, the chain has {}", q.len(), self.dof())))
        }
    }

    /// The tip pose in the base frame for movable-joint values `q` (base to tip).
    pub fn forward(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        self.check_len(q)?;
        Ok(self.frames(q).last().map_or_else(Isometry3::identity, |(t, _)| *t))
    }

    /// After each joint: the pose of the joint's child frame in the base, and whether it moves.
    fn frames(&self, q: &[f64]) -> Vec<(Isometry3<f64>, bool)> {
        let mut t = Isometry3::identity();
        let mut qi = q.iter();
        self.joints
            .iter()
            .map(|j| {
                let v = if j.is_movable() { *qi.next().unwrap_or(&0.0) } else { 0.0 };
                t *= j.parent_from_joint * j.motion(v);
                (t, j.is_movable())
            })
            .collect()
    }

    /// The 6 x n geometric Jacobian of the tip (rows: linear velocity, angular velocity, base frame).
    pub fn jacobian(&self, q: &[f64]) -> Result<DMatrix<f64>> {
        self.check_len(q)?;
        let frames = self.frames(q);
        let tip = frames.last().map_or_else(Isometry3::identity, |(t, _)| *t).translation.vector;
        let mut jac = DMatrix::zeros(6, self.dof());
        let mut col = 0;
        for (joint, (frame, movable)) in self.joints.iter().zip(&frames) {
            if !movable {
                continue;
            }
            let axis = frame.rotation * joint.axis.into_inner();
            let (lin, ang) = match joint.kind {
                JointKind::Prismatic => (axis, Vector3::zeros()),
                _ => (axis.cross(&(tip - frame.translation.vector)), axis),
            };
            jac.fixed_view_mut::<3, 1>(0, col).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, col).copy_from(&ang);
            col += 1;
        }
        Ok(jac)
    }

    /// The smallest singular value of the Jacobian at `q`: near zero at a singularity, where
    /// some tip motion needs unbounded joint speed (m/rad-scaled, mixed units as in the Jacobian).
    pub fn min_singular_value(&self, q: &[f64]) -> Result<f64> {
        let jac = self.jacobian(q)?;
        let values = jac.svd(false, false).singular_values;
        // A chain with fewer than six joints has a rank-deficient 6 x n Jacobian by construction:
        // only its n values say anything.
        Ok(values.iter().take(self.dof().min(6)).copied().fold(f64::INFINITY, f64::min))
    }

    /// Limits of the movable joints.
    pub fn limits(&self) -> Vec<(f64, f64)> {
        self.joints.iter().filter(|j| j.is_movable()).map(|j| j.limits).collect()
    }

    /// A configuration drawn within the limits (unlimited joints within ±π), one `uniform()`
    /// draw in `[0, 1)` per movable joint, base to tip.
    pub fn sample_configuration(&self, uniform: &mut dyn FnMut() -> f64) -> Vec<f64> {
        sample_within(&self.limits(), uniform)
    }
}

/// One value drawn within each range (unlimited ones within +-pi), one `uniform()` draw in
/// `[0, 1)` each, in order.
fn sample_within(limits: &[(f64, f64)], uniform: &mut dyn FnMut() -> f64) -> Vec<f64> {
    limits
        .iter()
        .map(|(lo, hi)| {
            let (lo, hi) = (lo.max(-std::f64::consts::PI), hi.min(std::f64::consts::PI));
            lo + (hi - lo) * uniform()
        })
        .collect()
}

/// Settings of [`solve_ik`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkParams {
    /// Extra attempts from pseudo-random starts within the limits when the seed does not
    /// converge (default 8). The starts are derived from the target, so results are repeatable.
    pub restarts: usize,
    /// Position tolerance, m (default 1e-4).
    pub tolerance_m: f64,
    /// Orientation tolerance, rad (default 1e-3).
    pub tolerance_rad: f64,
    /// Iterations (default 200).
    pub max_iterations: usize,
    /// Damping of the least-squares step (default 0.05).
    pub damping: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        Self { restarts: 8, tolerance_m: 1e-4, tolerance_rad: 1e-3, max_iterations: 200, damping: 0.05 }
    }
}

/// Joints that IK moves as one. The joints of a group take equal shares of one variable, as the
/// Stretch's four telescoping arm segments follow the one arm extension that stretch_body
/// commands; joints in no group move on their own. Without it, damped least squares saturates one
/// segment after another and can settle short of a target the arm reaches.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct JointCoupling {
    /// Groups of movable-joint indices (chain order).
    pub groups: Vec<Vec<usize>>,
}

impl JointCoupling {
    /// The IK variables for a chain with `dof` movable joints: each group is one variable, and
    /// every other joint one of its own, ordered by their first joint. Refuses indices out of
    /// range, joints in two groups and empty groups.
    fn variables(&self, dof: usize) -> Result<Vec<Vec<usize>>> {
        let mut owner: Vec<Option<usize>> = vec![None; dof];
        for (g, group) in self.groups.iter().enumerate() {
            if group.is_empty() {
                return Err(Error::Kinematics(format!("joint coupling group {g} is empty")));
            }
            for &i in group {
                match owner.get_mut(i) {
                    None => {
                        return Err(Error::Kinematics(format!(
                            "joint coupling names joint {i}, the chain has {dof} movable joints"
                        )));
                    }
                    Some(Some(_)) => return Err(Error::Kinematics(format!("joint {i} is in two coupling groups"))),
                    Some(slot) => *slot = Some(g),
                }
            }
        }
        let mut variables = Vec::new();
        let mut placed = vec![false; self.groups.len()];
        for (i, o) in owner.iter().enumerate() {
            match o {
                None => variables.push(vec![i]),
                Some(g) if !placed[*g] => {
                    placed[*g] = true;
                    variables.push(self.groups[*g].clone());
                }
                Some(_) => {}
            }
        }
        Ok(variables)
    }
}

/// Damped least-squares IK from `seed`, clamping every step to the joint limits, with
/// [`IkParams::restarts`] further tries from other starts. Returns the joint values, or
/// [`Error::Unreachable`] with the smallest remaining error when no try converges (the target is
/// out of reach or needs joints beyond their limits).
pub fn solve_ik(chain: &Chain, target: &Isometry3<f64>, seed: &[f64], params: &IkParams) -> Result<Vec<f64>> {
    solve_ik_coupled(chain, target, seed, params, &JointCoupling::default())
}

/// [`solve_ik`] with coupled joints: the joints of each group of `coupling` end with equal
/// values, and the seed's values of a group count by their sum.
pub fn solve_ik_coupled(
    chain: &Chain,
    target: &Isometry3<f64>,
    seed: &[f64],
    params: &IkParams,
    coupling: &JointCoupling,
) -> Result<Vec<f64>> {
    chain.check_len(seed)?;
    let finite = target.translation.vector.iter().chain(target.rotation.coords.iter()).all(|v| v.is_finite());
    if !finite || seed.iter().any(|v| !v.is_finite()) {
        return Err(Error::Kinematics("the target pose and the seed must be finite numbers".into()));
    }
    let variables = coupling.variables(chain.dof())?;
    let joint_limits = chain.limits();
    // A variable is the sum of its joints: its limits are the joints' common range times their count.
    let limits: Vec<(f64, f64)> = variables
        .iter()
        .map(|v| {
            let lo = v.iter().map(|&i| joint_limits[i].0).fold(f64::MIN, f64::max);
            let hi = v.iter().map(|&i| joint_limits[i].1).fold(f64::MAX, f64::min);
            #[allow(clippy::cast_precision_loss)]
            let n = v.len() as f64;
            (lo * n, hi * n)
        })
        .collect();
    let problem = Problem { chain, target, variables: &variables, limits: &limits, params };
    // Starts for the restarts: a tiny generator seeded by the target, so a call is repeatable.
    let t = target.translation.vector;
    let mut state = (t.x.to_bits() ^ t.y.to_bits().rotate_left(21) ^ t.z.to_bits().rotate_left(42)) | 1;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        #[allow(clippy::cast_precision_loss)]
        let u = (state >> 11) as f64 / (1u64 << 53) as f64;
        u
    };
    let mut best = Error::Unreachable { position_error_m: f64::MAX, rotation_error_rad: f64::MAX };
    for attempt in 0..=params.restarts {
        let start: Vec<f64> = if attempt == 0 {
            variables.iter().map(|v| v.iter().map(|&i| seed[i]).sum()).collect()
        } else {
            sample_within(&limits, &mut uniform)
        };
        match problem.solve_from(&start) {
            Ok(u) => return Ok(problem.joints(&u)),
            Err(Error::Unreachable { position_error_m, rotation_error_rad }) => {
                if let Error::Unreachable { position_error_m: p, .. } = best
                    && position_error_m < p
                {
                    best = Error::Unreachable { position_error_m, rotation_error_rad };
                }
            }
            Err(e) => return Err(e),
        }
    }
    Err(best)
}

/// Step limit of one IK iteration per variable (radians or metres): large steps overshoot.
const MAX_IK_STEP: f64 = 0.4;

/// One IK problem in its variables (see [`JointCoupling`]).
struct Problem<'a> {
    chain: &'a Chain,
    target: &'a Isometry3<f64>,
    variables: &'a [Vec<usize>],
    limits: &'a [(f64, f64)],
    params: &'a IkParams,
}

impl Problem<'_> {
    /// Joint values of variable values: equal shares within a group.
    fn joints(&self, u: &[f64]) -> Vec<f64> {
        let mut q = vec![0.0; self.chain.dof()];
        for (v, value) in self.variables.iter().zip(u) {
            #[allow(clippy::cast_precision_loss)]
            let share = value / v.len() as f64;
            for &i in v {
                q[i] = share;
            }
        }
        q
    }

    fn solve_from(&self, start: &[f64]) -> Result<Vec<f64>> {
        let params = self.params;
        let mut u: Vec<f64> = start.iter().zip(self.limits).map(|(v, (lo, hi))| v.clamp(*lo, *hi)).collect();
        let (mut pos_err, mut rot_err) = (f64::MAX, f64::MAX);
        for _ in 0..params.max_iterations {
            let q = self.joints(&u);
            let current = self.chain.forward(&q)?;
            let dp = self.target.translation.vector - current.translation.vector;
            let dr = (self.target.rotation * current.rotation.inverse()).scaled_axis();
            (pos_err, rot_err) = (dp.norm(), dr.norm());
            if pos_err < params.tolerance_m && rot_err < params.tolerance_rad {
                return Ok(u);
            }
            let e = DVector::from_column_slice(&[dp.x, dp.y, dp.z, dr.x, dr.y, dr.z]);
            let joint_jacobian = self.chain.jacobian(&q)?;
            // d(pose)/d(variable): the mean of its joints' columns, each joint moving by 1/n.
            let mut j = DMatrix::zeros(6, self.variables.len());
            for (c, v) in self.variables.iter().enumerate() {
                #[allow(clippy::cast_precision_loss)]
                let n = v.len() as f64;
                for &i in v {
                    let column = joint_jacobian.column(i) / n;
                    let mut target_column = j.column_mut(c);
                    target_column += column;
                }
            }
            let lambda2 = params.damping * params.damping;
            let jjt = &j * j.transpose() + DMatrix::identity(6, 6) * lambda2;
            let Some(step) = jjt.lu().solve(&e).map(|y| j.transpose() * y) else {
                return Err(Error::Kinematics("singular step in IK".into()));
            };
            let largest = step.amax();
            let scale = if largest > MAX_IK_STEP { MAX_IK_STEP / largest } else { 1.0 };
            for (i, v) in u.iter_mut().enumerate() {
                let (lo, hi) = self.limits[i];
                *v = (*v + scale * step[i]).clamp(lo, hi);
            }
        }
        Err(Error::Unreachable { position_error_m: pos_err, rotation_error_rad: rot_err })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_LINK: &str = r#"<robot name="planar">
      <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="fixed_tip" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="1 0 0"/></joint>
    </robot>"#;

    #[test]
    fn planar_arm_forward_and_jacobian() {
        let c = Chain::from_urdf_str(TWO_LINK, "base", "tip").unwrap();
        assert_eq!(c.joint_names(), ["j1", "j2"]);
        let t = c.forward(&[std::f64::consts::FRAC_PI_2, 0.0]).unwrap();
        assert!((t.translation.vector - Vector3::new(0.0, 2.0, 0.0)).norm() < 1e-12);
        // Jacobian against finite differences.
        let q = [0.3, -0.7];
        let j = c.jacobian(&q).unwrap();
        for k in 0..2 {
            let mut qp = q;
            qp[k] += 1e-7;
            let d = (c.forward(&qp).unwrap().translation.vector - c.forward(&q).unwrap().translation.vector) / 1e-7;
            assert!((d - j.fixed_view::<3, 1>(0, k).into_owned()).norm() < 1e-5);
        }
    }

    #[test]
    fn backwards_or_missing_joint_limits_and_non_finite_targets_are_refused() {
        let backwards = TWO_LINK.replacen(r#"lower="-3" upper="3""#, r#"lower="1" upper="-1""#, 1);
        let e = Chain::from_urdf_str(&backwards, "base", "tip").unwrap_err().to_string();
        assert!(e.contains("j1") && e.contains("lower"), "{e}");
        let nan = TWO_LINK.replacen(r#"upper="3""#, r#"upper="nan""#, 1);
        assert!(Chain::from_urdf_str(&nan, "base", "tip").is_err());
        let c = Chain::from_urdf_str(TWO_LINK, "base", "tip").unwrap();
        let nowhere = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert!(matches!(solve_ik(&c, &nowhere, &[0.0, 0.0], &IkParams::default()), Err(Error::Kinematics(_))));
    }

    #[test]
    fn ik_reaches_a_reachable_target_and_reports_an_unreachable_one() {
        let c = Chain::from_urdf_str(TWO_LINK, "base", "tip").unwrap();
        let target = c.forward(&[0.4, 0.9]).unwrap();
        let q = solve_ik(&c, &target, &[0.0, 0.1], &IkParams::default()).unwrap();
        let reached = c.forward(&q).unwrap();
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-4);
        let far = Isometry3::translation(5.0, 0.0, 0.0);
        assert!(matches!(solve_ik(&c, &far, &[0.0, 0.0], &IkParams::default()), Err(Error::Unreachable { .. })));
    }

    #[test]
    fn coupled_joints_end_equal_and_bad_couplings_are_refused() {
        let c = Chain::from_urdf_str(TWO_LINK, "base", "tip").unwrap();
        // j1 = j2 = a: the tip is at (cos a + cos 2a, sin a + sin 2a).
        let target = c.forward(&[0.5, 0.5]).unwrap();
        let coupling = JointCoupling { groups: vec![vec![0, 1]] };
        let q = solve_ik_coupled(&c, &target, &[0.1, 0.3], &IkParams::default(), &coupling).unwrap();
        assert!((q[0] - q[1]).abs() < 1e-12 && (q[0] - 0.5).abs() < 1e-3, "{q:?}");
        // A pose off the coupled family is unreachable although the free arm reaches it.
        let off = c.forward(&[0.2, 1.1]).unwrap();
        assert!(solve_ik(&c, &off, &[0.0, 0.1], &IkParams::default()).is_ok());
        let err = solve_ik_coupled(&c, &off, &[0.0, 0.1], &IkParams::default(), &coupling).unwrap_err();
        assert!(matches!(err, Error::Unreachable { .. }), "{err}");
        for bad in [vec![vec![0, 2]], vec![vec![0], vec![0, 1]], vec![vec![]]] {
            let e = solve_ik_coupled(&c, &target, &[0.0, 0.0], &IkParams::default(), &JointCoupling { groups: bad });
            assert!(matches!(e, Err(Error::Kinematics(_))));
        }
    }

    #[test]
    fn broken_urdf_and_wrong_links_are_clear_errors() {
        assert!(matches!(Chain::from_urdf_str("<robot", "a", "b"), Err(Error::Urdf(_))));
        let e = Chain::from_urdf_str(TWO_LINK, "base", "nowhere").unwrap_err();
        assert!(e.to_string().contains("nowhere"));
        let c = Chain::from_urdf_str(TWO_LINK, "base", "tip").unwrap();
        assert!(matches!(c.forward(&[0.0]), Err(Error::Kinematics(_))));
    }
}
