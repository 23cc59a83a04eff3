//! Our MJCF of the planar walker, generated from a task's parameters.
//!
//! Geometry (DESIGN.md section 3, the DeepMind Control Suite walker's dimensions): a torso
//! capsule (radius 0.07, half-length 0.3) whose centre starts 1.3 m up; under each side of
//! its lower end (y = -0.05 right, +0.05 left) a thigh (0.05, 0.225), a leg (0.04, 0.25)
//! and a foot capsule lying along x (0.05, half-length `L`, 0.1 nominal). The foot's heel
//! stays 0.04 m behind the ankle for every `L`, so a longer foot reaches further forward.
//! Standing straight, the soles touch the floor exactly when the torso centre is at 1.3.
//!
//! Each body frame sits on its parent joint, so every joint is at its body's origin.
//! Joints: root slide z, slide x and pitch (no damping, no armature, unlimited); hips
//! `[-20, 100]` deg, knees `[-150, 0]`, ankles `[-45, 45]`, all about `-y` so that positive
//! hip angles swing the thigh forward; damping per task (0.1 nominal), armature 0.01.
//! Motors with gears 100 / 50 / 20 and controls in `[-1, 1]`. Physics step 0.0025 s.
//!
//! Mass properties are written as explicit `<inertial>` elements computed here from the
//! capsules and the task's densities (total 28.54 kg nominal). That makes the in-place
//! update of [`crate::WalkerEnv::set_task`] write exactly the numbers an XML rebuild would
//! contain, so both give bit-identical trajectories (tested).
//!
//! Only walker-floor contacts exist: walker geoms have `contype=1 conaffinity=0`, the
//! floor `contype=0 conaffinity=1`. MuJoCo takes the element-wise maximum of two geoms'
//! frictions, so the floor's friction is 0 and each walker geom's own (per-task) friction
//! is the contact's. The floor plane passes through the origin, tilted about `y` by the
//! slope.

use crate::params::{BODIES, HINGES, WalkerParams};
use std::f64::consts::PI;
use std::fmt::Write;

/// Physics step, s.
pub const TIMESTEP: f64 = 0.0025;
/// Physics steps per control step (40 Hz control).
pub const N_SUBSTEPS: usize = 10;
/// Initial height of the torso centre, m.
pub const TORSO_HEIGHT: f64 = 1.3;
/// Distance from ankle to heel end of the foot's cylinder, m.
pub const HEEL: f64 = 0.04;

/// Motor gears of hip, knee, ankle.
pub const GEARS: [f64; 3] = [100.0, 50.0, 20.0];
/// Joint ranges (deg) of hip, knee, ankle.
pub const RANGES_DEG: [(f64, f64); 3] = [(-20.0, 100.0), (-150.0, 0.0), (-45.0, 45.0)];

/// Index of the floor geom and of the torso body in the compiled model.
pub const FLOOR_GEOM: usize = 0;
pub const TORSO_BODY: usize = 1;

/// A capsule in its body's frame: radius, half-length of the cylinder, centre, and
/// whether its axis is the body's `x` (feet) or `z` (everything else).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capsule {
    pub radius: f64,
    pub half_length: f64,
    pub center: [f64; 3],
    pub along_x: bool,
}

impl Capsule {
    /// Volume `pi r^2 (2h) + 4/3 pi r^3`.
    pub fn volume(&self) -> f64 {
        let (r, h) = (self.radius, self.half_length);
        PI * r * r * 2.0 * h + 4.0 / 3.0 * PI * r * r * r
    }

    /// Mass and principal moments (in the body axes x, y, z) about the centre, for a
    /// uniform density: the cylinder `m_c` contributes `m_c r^2/2` about the axis and
    /// `m_c (r^2/4 + (2h)^2/12)` across it; the two hemispheres (together `m_s`) contribute
    /// `2 m_s r^2 / 5` about the axis and `m_s (2r^2/5 + h^2 + 3hr/4)` across it (parallel
    /// axes from each hemisphere's centroid, `3r/8` from its flat face).
    pub fn inertial(&self, density: f64) -> (f64, [f64; 3]) {
        let (r, h) = (self.radius, self.half_length);
        let m_c = density * PI * r * r * 2.0 * h;
        let m_s = density * 4.0 / 3.0 * PI * r * r * r;
        let axial = m_c * r * r / 2.0 + m_s * 2.0 * r * r / 5.0;
        let across = m_c * (r * r / 4.0 + (2.0 * h).powi(2) / 12.0)
            + m_s * (2.0 * r * r / 5.0 + h * h + 3.0 * h * r / 4.0);
        let diag = if self.along_x {
            [axial, across, across]
        } else {
            [across, across, axial]
        };
        (m_c + m_s, diag)
    }

    /// End points of the cylinder's axis in the body frame (for drawing).
    pub fn ends(&self) -> ([f64; 3], [f64; 3]) {
        let c = self.center;
        let h = self.half_length;
        if self.along_x {
            ([c[0] - h, c[1], c[2]], [c[0] + h, c[1], c[2]])
        } else {
            ([c[0], c[1], c[2] - h], [c[0], c[1], c[2] + h])
        }
    }
}

/// The capsule of each body (order of [`BODIES`]) for a foot half-length `foot`.
pub fn capsules(foot: f64) -> [Capsule; 7] {
    let torso = Capsule {
        radius: 0.07,
        half_length: 0.3,
        center: [0.0; 3],
        along_x: false,
    };
    let thigh = Capsule {
        radius: 0.05,
        half_length: 0.225,
        center: [0.0, 0.0, -0.225],
        along_x: false,
    };
    let leg = Capsule {
        radius: 0.04,
        half_length: 0.25,
        center: [0.0, 0.0, -0.25],
        along_x: false,
    };
    let foot = Capsule {
        radius: 0.05,
        half_length: foot,
        center: [foot - HEEL, 0.0, 0.0],
        along_x: true,
    };
    [torso, thigh, leg, foot, thigh, leg, foot]
}

/// Position of each body's frame in its parent's frame (the torso's in the world).
pub fn body_offsets() -> [[f64; 3]; 7] {
    let hip = |y: f64| [0.0, y, -0.3];
    [
        [0.0, 0.0, TORSO_HEIGHT],
        hip(-0.05),
        [0.0, 0.0, -0.45],
        [0.0, 0.0, -0.5],
        hip(0.05),
        [0.0, 0.0, -0.45],
        [0.0, 0.0, -0.5],
    ]
}

/// Mass, centre of mass (body frame) and diagonal inertia of each body.
pub fn inertials(p: &WalkerParams) -> [(f64, [f64; 3], [f64; 3]); 7] {
    let caps = capsules(p.foot_half_length);
    std::array::from_fn(|b| {
        let (m, diag) = caps[b].inertial(p.density[b]);
        (m, caps[b].center, diag)
    })
}

/// The floor's orientation: a rotation by `-slope` about `y`, which maps the floor's `x`
/// to `(cos s, 0, sin s)` (uphill for `s > 0`) and its normal to `(-sin s, 0, cos s)`.
pub fn floor_quat(slope: f64) -> [f64; 4] {
    [(slope / 2.0).cos(), 0.0, -(slope / 2.0).sin(), 0.0]
}

/// Formats numbers with Rust's shortest round-trip representation, so MuJoCo parses
/// back exactly the `f64`s computed here.
fn nums(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The MJCF of the walker with the physics of `p`.
pub fn walker_xml(p: &WalkerParams) -> String {
    let caps = capsules(p.foot_half_length);
    let offs = body_offsets();
    let inert = inertials(p);
    let mut x = String::with_capacity(6000);
    // `write!` into a String cannot fail; the results are ignored on purpose.
    let _ = writeln!(x, "<mujoco model=\"trmrl-walker\">");
    let _ = writeln!(x, "  <compiler angle=\"degree\"/>");
    let _ = writeln!(x, "  <option timestep=\"{TIMESTEP:?}\"/>");
    let _ = writeln!(
        x,
        "  <default>\n    <joint armature=\"0.01\" limited=\"true\" solimplimit=\"0 0.99 0.01\"/>\n    \
         <geom type=\"capsule\" contype=\"1\" conaffinity=\"0\" condim=\"3\"/>\n    \
         <motor ctrllimited=\"true\" ctrlrange=\"-1 1\"/>\n  </default>"
    );
    let _ = writeln!(x, "  <worldbody>");
    let _ = writeln!(
        x,
        "    <geom name=\"floor\" type=\"plane\" size=\"0 0 0.25\" quat=\"{}\" contype=\"0\" conaffinity=\"1\" friction=\"0 0 0\"/>",
        nums(&floor_quat(p.slope))
    );
    let geom = |x: &mut String, indent: &str, b: usize| {
        let c = caps[b];
        let (m, ipos, diag) = inert[b];
        let _ = writeln!(
            x,
            "{indent}<inertial pos=\"{}\" mass=\"{m:?}\" diaginertia=\"{}\"/>",
            nums(&ipos),
            nums(&diag)
        );
        let axis = if c.along_x { " zaxis=\"1 0 0\"" } else { "" };
        let _ = writeln!(
            x,
            "{indent}<geom name=\"{}\" pos=\"{}\"{axis} size=\"{}\" friction=\"{}\"/>",
            BODIES[b],
            nums(&c.center),
            nums(&[c.radius, c.half_length]),
            nums(&p.friction[b])
        );
    };
    // Torso with the three root joints.
    let _ = writeln!(x, "    <body name=\"torso\" pos=\"{}\">", nums(&offs[0]));
    for (name, kind, axis) in [
        ("rootz", "slide", "0 0 1"),
        ("rootx", "slide", "1 0 0"),
        ("rooty", "hinge", "0 -1 0"),
    ] {
        let _ = writeln!(
            x,
            "      <joint name=\"{name}\" type=\"{kind}\" axis=\"{axis}\" limited=\"false\" damping=\"0\" armature=\"0\"/>"
        );
    }
    geom(&mut x, "      ", 0);
    // Each side: thigh > leg > foot, each body on its joint.
    for side in 0..2 {
        let mut indent = String::from("      ");
        for (k, &(lo, hi)) in RANGES_DEG.iter().enumerate() {
            let b = 1 + 3 * side + k;
            let j = 3 * side + k;
            let _ = writeln!(
                x,
                "{indent}<body name=\"{}\" pos=\"{}\">",
                BODIES[b],
                nums(&offs[b])
            );
            indent.push_str("  ");
            let _ = writeln!(
                x,
                "{indent}<joint name=\"{}\" type=\"hinge\" axis=\"0 -1 0\" range=\"{lo:?} {hi:?}\" damping=\"{:?}\"/>",
                HINGES[j], p.damping[j]
            );
            geom(&mut x, &indent, b);
        }
        for _ in 0..3 {
            indent.truncate(indent.len() - 2);
            let _ = writeln!(x, "{indent}</body>");
        }
    }
    let _ = writeln!(x, "    </body>\n  </worldbody>");
    let _ = writeln!(x, "  <actuator>");
    for (j, hinge) in HINGES.iter().enumerate() {
        let _ = writeln!(
            x,
            "    <motor name=\"{hinge}\" joint=\"{hinge}\" gear=\"{:?}\"/>",
            GEARS[j % 3]
        );
    }
    let _ = writeln!(x, "  </actuator>");
    // The reward's speed is the whole walker's centre-of-mass velocity (as DMC's).
    let _ = writeln!(
        x,
        "  <sensor>\n    <subtreelinvel name=\"torso_subtreelinvel\" body=\"torso\"/>\n  </sensor>"
    );
    let _ = writeln!(x, "</mujoco>");
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_mass_is_dmc_walker_mass() {
        let total: f64 = inertials(&WalkerParams::nominal())
            .iter()
            .map(|i| i.0)
            .sum();
        assert!((total - 28.54).abs() < 0.01, "total mass {total}");
    }

    #[test]
    fn capsule_inertia_limits() {
        // A capsule with h = 0 is a sphere: 2/5 m r^2 about every axis.
        let s = Capsule {
            radius: 0.1,
            half_length: 0.0,
            center: [0.0; 3],
            along_x: false,
        };
        let (m, d) = s.inertial(1000.0);
        for v in d {
            assert!((v - 0.4 * m * 0.01).abs() < 1e-12);
        }
        // A long thin one approaches a rod: m L^2 / 12 across.
        let rod = Capsule {
            radius: 1e-3,
            half_length: 1.0,
            ..s
        };
        let (m, d) = rod.inertial(1000.0);
        assert!((d[0] / (m * 4.0 / 12.0) - 1.0).abs() < 1e-2);
    }

    #[test]
    fn xml_mentions_every_body_and_round_trips_numbers() {
        let mut p = WalkerParams::nominal();
        p.density[2] = 1234.567890123;
        let xml = walker_xml(&p);
        for b in BODIES {
            assert!(xml.contains(&format!("body name=\"{b}\"")), "{b}");
        }
        let (m, _, _) = inertials(&p)[2];
        assert!(xml.contains(&format!("mass=\"{m:?}\"")));
    }
}
