//! Writes the MuJoCo model (MJCF) of the hand from the Allegro facts.
//!
//! Simple geoms only: a box palm, capsule links and sphere fingertips. Joints carry the real
//! axes and limits; each has a motor whose torque the firmware PD law sets (see `World`).
//! Orientations are URDF-style roll-pitch-yaw about fixed axes (`eulerseq="XYZ"`).

use std::fmt::Write;

use blindswitch_allegro::{FINGER_GEOMETRY, JOINT_SPECS};

use crate::catalog::{Bottle, Shape};
use crate::imperfect::HandImperfections;
use crate::scene::Placement;

/// Physics time step, in seconds. 2 ms keeps a 90 s trial above 100x real time on two
/// cores (1 ms steps gave 46x); the hand driver then ticks every other step (250 Hz, the
/// nearest step multiple at or above the firmware's 3 ms period), and frames (10 ms) and
/// policy ticks (100 ms) stay whole numbers of steps.
pub const TIMESTEP_S: f64 = 0.002;
/// Reflected rotor inertia of each joint, in kg m^2. The Allegro's geared motors make this
/// dominate the tiny link inertias; it is what keeps the stiff firmware gains stable.
pub const ARMATURE_KG_M2: f64 = 0.002;
/// Viscous damping of the perfect hand's joints, in N m s / rad (the model's first value,
/// kept by the `sim-ideal` profile; `sim` takes the figure of Drake's Allegro model).
pub const IDEAL_DAMPING_NM_S: f64 = 0.005;
/// Suffix of the rotor body and joint of a hand joint with backlash: the motor side, which the
/// actuator turns and the position sensor reads; the link follows it within +-backlash/2.
pub const ROTOR_SUFFIX: &str = "_rotor";
/// Radius of the link capsules, in metres.
pub const LINK_RADIUS_M: f64 = 0.0098;
/// Height of the palm above the world origin, in metres.
pub const PALM_HEIGHT_M: f64 = 0.3;

const FINGER_NAMES: [&str; 4] = ["index", "middle", "ring", "thumb"];

fn v3(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

/// How much longer the simulated lip is than the catalog's `lid_tab_m`, in metres: the thumb
/// presses the shut lip's outer face with about 3.5 N when it feels for it, and its distal
/// joints give under that push and let the tip sink; with a lip 4 mm or 10 mm longer than the
/// tab the tip slipped out under it in up to a third of the shut attempts, with 16 mm in none
/// within the evaluation's offsets (docs/lid.md).
pub const LIP_BELOW_TAB_M: f64 = 0.016;
/// Friction of the lip (a rubbery tab): with the bodies' 0.8 the pressed tip slid down the
/// lip's face and escaped under it where the thumb meets it low in its abduction range.
const LIP_FRICTION: f64 = 1.5;
/// Half thickness of the lid disc, in metres.
pub const LID_HALF_THICKNESS_M: f64 = 0.003;
/// Slide range of the bottle along its axis either side of the window centre, in metres.
pub const SLIDE_RANGE_M: f64 = 0.05;

/// The perfect hand model alone, as MJCF text (the kinematics the placement is found on).
pub fn hand_model() -> String {
    model(None, &HandImperfections::IDEAL)
}

/// The hand alone with its joints' friction, damping and backlash, as MJCF text.
pub fn imperfect_hand_model(hand: &HandImperfections) -> String {
    model(None, hand)
}

/// The hand holding a bottle, as MJCF text.
pub fn scene_model(bottle: &Bottle, placement: &Placement, hand: &HandImperfections) -> String {
    model(Some((bottle, placement)), hand)
}

/// The extra attributes of a hand joint, empty on the perfect hand (its model text stays what
/// it was, so its runs stay the same to the bit).
fn joint_attributes(hand: &HandImperfections) -> String {
    let mut out = String::new();
    if hand.damping_nm_s != IDEAL_DAMPING_NM_S {
        let _ = write!(out, r#" damping="{}""#, hand.damping_nm_s);
    }
    if hand.friction_nm > 0.0 {
        let _ = write!(out, r#" frictionloss="{}""#, hand.friction_nm);
    }
    out
}

/// Points of a cross-section of half width `hx` and half height `hz`, in the x-z plane.
fn section(shape: Shape, hx: f64, hz: f64) -> Vec<[f64; 2]> {
    match shape {
        Shape::Box => vec![[-hx, -hz], [hx, -hz], [hx, hz], [-hx, hz]],
        Shape::Cylinder | Shape::Oval => (0..SECTION_POINTS)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / f64::from(SECTION_POINTS);
                [hx * a.cos(), hz * a.sin()]
            })
            .collect(),
    }
}

/// Points around a round or oval section of a mesh: the hull's facets are then within 0.5%
/// of the true surface (1 - cos(pi / 32)).
const SECTION_POINTS: u32 = 32;

/// The vertices of a prism between two sections along y, as MJCF's `vertex` list: `near` at
/// `y0`, `far` at `y1`.
fn prism(near: &[[f64; 2]], y0: f64, far: &[[f64; 2]], y1: f64) -> String {
    let ends = near.iter().map(|[x, z]| [*x, y0, *z]).chain(far.iter().map(|[x, z]| [*x, y1, *z]));
    ends.map(v3).collect::<Vec<_>>().join("  ")
}

/// The bottle's body, lid and lip, and the meshes (an `<asset>` section, empty for a plain
/// cylinder) that a non-round or tapered body needs.
fn bottle_body(b: &Bottle, p: &Placement) -> (String, String) {
    let r = b.radius_m;
    let half_len = 0.5 * b.length_m;
    let t = LID_HALF_THICKNESS_M;
    let (cap_hx, cap_hz) = (b.cap_half_width(), b.cap_half_height());
    // The lip reaches LIP_BELOW_TAB_M further down than the catalog's tab size, so that the
    // thumb coming back at lip height meets it squarely and does not slip under it. Across
    // the axis it spans from 0.45 r towards the palm to 0.75 r away from it: the returning
    // tip comes in from the palm side, and a narrower lip was only grazed (the bottle rolled
    // away) when the bottle sat far out.
    let tab = b.lid_tab_m + LIP_BELOW_TAB_M;
    let tab_hx = b.lid_tab_width_m.map_or(0.6 * cap_hx, |w| 0.5 * w);
    let mu = b.friction;
    let compliance = b.contact_timeconst_s.map(|tc| format!(r#" solref="{tc} 1""#)).unwrap_or_default();
    let mut assets = String::new();
    let body_geom = if b.is_plain_cylinder() {
        format!(
            r#"<geom name="bottle" class="object" type="cylinder" size="{r} {half_len}" pos="0 {body_y} 0" euler="1.5707963 0 0" mass="{m}" friction="{mu} 0.005 0.0001"{compliance} rgba="0.35 0.55 0.8 1"/>"#,
            body_y = p.cap_y_m - half_len,
            m = b.mass_kg,
        )
    } else {
        // A convex mesh in the bottle body's own frame: the cap end's section at the cap, the
        // base's (taper x larger) a body length further in.
        let near = section(b.shape, b.half_width(), r);
        let far = section(b.shape, b.taper * b.half_width(), b.taper * r);
        let _ = writeln!(
            assets,
            r#"    <mesh name="bottle_body" vertex="{}"/>"#,
            prism(&near, p.cap_y_m, &far, p.cap_y_m - b.length_m)
        );
        format!(
            r#"<geom name="bottle" class="object" type="mesh" mesh="bottle_body" mass="{m}" friction="{mu} 0.005 0.0001"{compliance} rgba="0.35 0.55 0.8 1"/>"#,
            m = b.mass_kg,
        )
    };
    let lid_geom = match b.shape {
        Shape::Cylinder => format!(
            r#"<geom name="lid" class="object" type="cylinder" size="{cap_hz} {t}" pos="0 {t} {neg}" euler="1.5707963 0 0" mass="0.004" rgba="0.9 0.5 0.2 1"/>"#,
            neg = -cap_hz
        ),
        Shape::Box => format!(
            r#"<geom name="lid" class="object" type="box" size="{cap_hx} {t} {cap_hz}" pos="0 {t} {neg}" mass="0.004" rgba="0.9 0.5 0.2 1"/>"#,
            neg = -cap_hz
        ),
        Shape::Oval => {
            let lid = section(b.shape, cap_hx, cap_hz)
                .into_iter()
                .map(|[x, z]| [x, z - cap_hz])
                .collect::<Vec<_>>();
            let _ = writeln!(
                assets,
                r#"    <mesh name="bottle_lid" vertex="{}"/>"#,
                prism(&lid, 0.0, &lid, 2.0 * t)
            );
            r#"<geom name="lid" class="object" type="mesh" mesh="bottle_lid" mass="0.004" rgba="0.9 0.5 0.2 1"/>"#.to_owned()
        }
    };
    let spring = if b.hinge_stiffness_nm_rad > 0.0 {
        format!(r#" stiffness="{}""#, b.hinge_stiffness_nm_rad)
    } else {
        String::new()
    };
    let body = format!(
        r#"      <body name="bottle" pos="{x} 0 {z}">
        <joint name="bottle_slide" type="slide" axis="0 1 0" range="{lo} {hi}" damping="2" frictionloss="{sf}" armature="0.01"/>
        <joint name="bottle_roll" axis="0 1 0" range="-0.2 0.2" stiffness="0.5" damping="0.05" armature="0.0001"/>
        {body_geom}
        <body name="lid" pos="0 {cap} {cap_hz}">
          <joint name="lid_hinge" axis="1 0 0" range="0 2.0" damping="0.001"{spring} armature="0.00002" solreflimit="0.004 1"/>
          {lid_geom}
          <geom name="lid_lip" class="object" type="box" size="{tab_hx} {t} {tab_hz}" pos="{tab_x} {t} {tab_z}" mass="0.001" friction="{lip_mu} 0.005 0.0001" rgba="0.9 0.4 0.1 1"/>
        </body>
      </body>
"#,
        x = p.axis_xz_m[0],
        z = p.axis_xz_m[1],
        lo = -SLIDE_RANGE_M,
        hi = SLIDE_RANGE_M,
        sf = b.slide_friction_n,
        cap = p.cap_y_m,
        lip_mu = LIP_FRICTION,
        tab_hz = 0.5 * tab,
        tab_x = 0.15 * cap_hx,
        tab_z = -2.0 * cap_hz - 0.5 * tab + 0.002,
    );
    (body, assets)
}

fn model(bottle: Option<(&Bottle, &Placement)>, hand: &HandImperfections) -> String {
    let attributes = joint_attributes(hand);
    let mut bodies = String::new();
    let mut tendons = String::new();
    for (f, geometry) in FINGER_GEOMETRY.iter().enumerate() {
        let name = FINGER_NAMES[f];
        let _ = writeln!(
            bodies,
            r#"      <body name="{name}_mount" pos="{}" euler="{}">"#,
            v3(geometry.mount_m),
            v3(geometry.mount_rpy_deg.map(f64::to_radians))
        );
        let mut depth = 0;
        for (i, link) in geometry.links_m.iter().enumerate().take(4) {
            let j = 4 * f + i;
            let spec = &JOINT_SPECS[j];
            let offset = if i == 0 { [0.0; 3] } else { geometry.links_m[i - 1] };
            let indent = "  ".repeat(4 + depth);
            if hand.backlash_rad > 0.0 {
                // The motor's rotor as a body of its own beside the link, on the same axis: the
                // actuator turns it, the sensor reads it, and a tendon's limit couples it to
                // the link only at either end of the play.
                let _ = writeln!(
                    bodies,
                    r#"{indent}<body name="{}{ROTOR_SUFFIX}" pos="{}"><joint name="{}{ROTOR_SUFFIX}" axis="{}" range="{} {}"{attributes}/><inertial pos="0 0 0" mass="1e-6" diaginertia="1e-10 1e-10 1e-10"/></body>"#,
                    spec.name,
                    v3(offset),
                    spec.name,
                    v3(geometry.axes[i]),
                    spec.lower_rad,
                    spec.upper_rad
                );
                // The mesh is as stiff as the 2 ms step allows (time constant 0.004 s, as the
                // lid's hinge limit): with MuJoCo's default 0.02 s the teeth gave under the
                // lid's push like a spring and the thumb stalled short of the detent (the
                // windows shrank from +-12 to +-2 mm even with no play at all).
                let half = 0.5 * hand.backlash_rad;
                let _ = writeln!(
                    tendons,
                    r#"    <fixed name="{0}_play" limited="true" range="{1} {half}" solreflimit="0.004 1"><joint joint="{0}{ROTOR_SUFFIX}" coef="1"/><joint joint="{0}" coef="-1"/></fixed>"#,
                    spec.name, -half
                );
            }
            let _ = writeln!(bodies, r#"{indent}<body name="{name}_link{i}" pos="{}">"#, v3(offset));
            // With backlash the link's joint carries no rotor inertia (its rotor is the body
            // above), only the bearing's friction.
            let link_attributes = if hand.backlash_rad > 0.0 {
                format!(r#" armature="0" damping="0" frictionloss="{}""#, hand.friction_nm)
            } else {
                attributes.clone()
            };
            let _ = writeln!(
                bodies,
                r#"{indent}  <joint name="{}" axis="{}" range="{} {}"{link_attributes}/>"#,
                spec.name,
                v3(geometry.axes[i]),
                spec.lower_rad,
                spec.upper_rad
            );
            if link.iter().any(|c| *c != 0.0) {
                let _ = writeln!(
                    bodies,
                    r#"{indent}  <geom name="{name}_link{i}" type="capsule" fromto="0 0 0 {}" size="{LINK_RADIUS_M}" mass="0.02"/>"#,
                    v3(*link)
                );
            }
            if i == 3 {
                let _ = writeln!(
                    bodies,
                    r#"{indent}  <geom name="{name}_tip" type="sphere" pos="{}" size="{}" mass="0.01" rgba="0.9 0.9 0.9 1"/>"#,
                    v3(*link),
                    geometry.tip_radius_m
                );
            }
            depth += 1;
        }
        for d in (0..depth).rev() {
            let _ = writeln!(bodies, "{}</body>", "  ".repeat(4 + d));
        }
        let _ = writeln!(bodies, "      </body>");
    }
    let mut actuators = String::new();
    let driven = if hand.backlash_rad > 0.0 { ROTOR_SUFFIX } else { "" };
    for spec in &JOINT_SPECS {
        let limit = spec.torque_limit();
        let _ = writeln!(
            actuators,
            r#"    <motor name="{0}" joint="{0}{driven}" gear="1" ctrlrange="{1} {2}"/>"#,
            spec.name, -limit, limit
        );
    }
    let tendons = if tendons.is_empty() { tendons } else { format!("  <tendon>\n{tendons}  </tendon>\n") };
    let (bottle, assets) = bottle.map(|(b, p)| bottle_body(b, p)).unwrap_or_default();
    let assets = if assets.is_empty() { assets } else { format!("  <asset>\n{assets}  </asset>\n") };
    format!(
        r#"<mujoco model="blindswitch-allegro">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="{TIMESTEP_S}" integrator="implicitfast"/>
  <default>
    <joint armature="{ARMATURE_KG_M2}" damping="{IDEAL_DAMPING_NM_S}" limited="true"/>
    <default class="object">
      <geom contype="2" conaffinity="1" condim="3"/>
    </default>
    <!-- Hand geoms collide with objects (contype 2) but not with each other: the real
         hand's links cannot reach each other through the ranges that matter here. -->
    <geom friction="0.8 0.005 0.0001" condim="3" contype="1" conaffinity="2" rgba="0.2 0.2 0.22 1"/>
  </default>
{assets}  <worldbody>
    <light pos="0 0 1" dir="0 0 -1"/>
    <body name="palm" pos="0 0 {PALM_HEIGHT_M}">
      <geom name="palm" type="box" size="0.0204 0.0565 0.0475" pos="-0.0093 0 -0.0475" mass="0.4"/>
{bodies}{bottle}    </body>
  </worldbody>
{tendons}  <actuator>
{actuators}  </actuator>
</mujoco>
"#
    )
}
