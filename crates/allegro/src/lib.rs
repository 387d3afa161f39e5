//! Facts of the Allegro Hand v4: joint limits, kinematics, the firmware PD law, PWM clamps and
//! count conversions.
//!
//! Taken from the public allegro_hand_ros v4 and ROS 2 drivers (docs/reference.md). The
//! simulator and the CAN driver both use this crate, so the simulated hand obeys the same
//! limits and control law as the real one.
//!
//! Knows nothing of MuJoCo, CAN sockets or the bus.
#![warn(missing_docs)]

use blindswitch_schemas::layout::JOINTS;

/// PD proportional gain of the firmware, in PWM counts per radian.
pub const KP: f64 = 4000.0;
/// PWM counts per unit of normalised torque (v4): `pwm = torque * 1200`.
pub const PWM_PER_TORQUE: f64 = 1200.0;
/// Rate of the hand's control loop and position stream (every 3 ms).
pub const CONTROL_HZ: f64 = 333.0;

/// One joint of the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSpec {
    /// Name, e.g. `index_j0`.
    pub name: &'static str,
    /// Lower limit, in radians.
    pub lower_rad: f64,
    /// Upper limit, in radians.
    pub upper_rad: f64,
    /// Largest PWM magnitude the firmware sends to this joint's motor.
    pub pwm_limit: f64,
    /// Derivative gain, in PWM counts per radian per second.
    pub kd: f64,
}

impl JointSpec {
    /// Clamps a target position to the joint's range.
    pub fn clamp(&self, angle_rad: f64) -> f64 {
        if angle_rad.is_nan() {
            return self.lower_rad.max(0.0).min(self.upper_rad);
        }
        angle_rad.clamp(self.lower_rad, self.upper_rad)
    }

    /// Largest torque magnitude, in normalised units.
    pub fn torque_limit(&self) -> f64 {
        self.pwm_limit / PWM_PER_TORQUE
    }
}

const fn finger(name: [&'static str; 4]) -> [JointSpec; 4] {
    [
        JointSpec { name: name[0], lower_rad: -0.47, upper_rad: 0.47, pwm_limit: 375.0, kd: 150.0 },
        JointSpec { name: name[1], lower_rad: -0.196, upper_rad: 1.61, pwm_limit: 675.0, kd: 200.0 },
        JointSpec { name: name[2], lower_rad: -0.174, upper_rad: 1.709, pwm_limit: 450.0, kd: 150.0 },
        JointSpec { name: name[3], lower_rad: -0.227, upper_rad: 1.618, pwm_limit: 285.0, kd: 150.0 },
    ]
}

const INDEX: [JointSpec; 4] = finger(["index_j0", "index_j1", "index_j2", "index_j3"]);
const MIDDLE: [JointSpec; 4] = finger(["middle_j0", "middle_j1", "middle_j2", "middle_j3"]);
const RING: [JointSpec; 4] = finger(["ring_j0", "ring_j1", "ring_j2", "ring_j3"]);
const THUMB: [JointSpec; 4] = [
    JointSpec { name: "thumb_j0", lower_rad: 0.263, upper_rad: 1.396, pwm_limit: 525.0, kd: 300.0 },
    JointSpec { name: "thumb_j1", lower_rad: -0.105, upper_rad: 1.163, pwm_limit: 405.0, kd: 200.0 },
    JointSpec { name: "thumb_j2", lower_rad: -0.189, upper_rad: 1.644, pwm_limit: 270.0, kd: 200.0 },
    JointSpec { name: "thumb_j3", lower_rad: -0.162, upper_rad: 1.719, pwm_limit: 270.0, kd: 150.0 },
];

/// Every joint, in message order (joint `i` of finger `f` at `4 * f + i`).
pub const JOINT_SPECS: [JointSpec; JOINTS] = [
    INDEX[0], INDEX[1], INDEX[2], INDEX[3], MIDDLE[0], MIDDLE[1], MIDDLE[2], MIDDLE[3], RING[0], RING[1],
    RING[2], RING[3], THUMB[0], THUMB[1], THUMB[2], THUMB[3],
];

/// Clamps every target to its joint's range.
pub fn clamp_targets(targets_rad: &[f64; JOINTS]) -> [f64; JOINTS] {
    std::array::from_fn(|j| JOINT_SPECS[j].clamp(targets_rad[j]))
}

/// The firmware PD law for one joint with a feed-forward torque: normalised torque
/// `(kp * e - kd * v + 1200 * effort) / 1200`, clamped to the joint's PWM limit (the
/// feed-forward goes in before the clamp, as the firmware sums it into one PWM value).
pub fn pd_torque(joint: usize, target_rad: f64, position_rad: f64, velocity_rad_s: f64, effort: f64) -> f64 {
    let spec = &JOINT_SPECS[joint];
    let pwm = KP * (target_rad - position_rad) - spec.kd * velocity_rad_s + effort * PWM_PER_TORQUE;
    pwm.clamp(-spec.pwm_limit, spec.pwm_limit) / PWM_PER_TORQUE
}

/// Velocity estimate of the firmware: a first-order low-pass over the position difference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityFilter {
    previous_rad: Option<f64>,
    velocity_rad_s: f64,
}

/// Weight of the newest difference in [`VelocityFilter`] (the ROS driver's filter).
pub const VELOCITY_FILTER_ALPHA: f64 = 0.4;

impl Default for VelocityFilter {
    fn default() -> Self {
        Self { previous_rad: None, velocity_rad_s: 0.0 }
    }
}

impl VelocityFilter {
    /// Feeds a position read `dt_s` after the previous one; returns the filtered velocity.
    pub fn update(&mut self, position_rad: f64, dt_s: f64) -> f64 {
        if let Some(previous) = self.previous_rad {
            if dt_s > 0.0 {
                let raw = (position_rad - previous) / dt_s;
                self.velocity_rad_s += VELOCITY_FILTER_ALPHA * (raw - self.velocity_rad_s);
            }
        }
        self.previous_rad = Some(position_rad);
        self.velocity_rad_s
    }

    /// The current estimate.
    pub fn velocity_rad_s(&self) -> f64 {
        self.velocity_rad_s
    }
}

/// The reference ROS driver's (allegro_hand_ros) low-pass over the position stream:
/// `p_f = 0.6 p_f + 0.198 (p_prev + p)`, then the velocity from the filtered positions'
/// difference, filtered the same way. Its gain at rest is 0.396 / 0.4 = 0.99, so a joint at
/// rest reads 1% short of its angle, and it lags a moving joint by about two ticks; its PD loop
/// runs on these values and its `joint_states` publish them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferenceFilter {
    /// The last raw position and velocity, once there is one.
    previous: Option<(f64, f64)>,
    position_rad: f64,
    velocity_rad_s: f64,
}

/// Weight of the filtered value's own past in [`ReferenceFilter`].
pub const REFERENCE_FILTER_KEEP: f64 = 0.6;
/// Weight of each of the last two raw values in [`ReferenceFilter`].
pub const REFERENCE_FILTER_TAKE: f64 = 0.198;

impl ReferenceFilter {
    /// Feeds a raw position read `dt_s` after the previous one; returns the filtered position
    /// and velocity. The first read starts the filter at its rest value for that position
    /// (the reference driver starts it at 0 and waits 100 reads before it commands torque).
    pub fn update(&mut self, raw_rad: f64, dt_s: f64) -> (f64, f64) {
        let (keep, take) = (REFERENCE_FILTER_KEEP, REFERENCE_FILTER_TAKE);
        match self.previous {
            None => {
                self.position_rad = 2.0 * take / (1.0 - keep) * raw_rad;
                self.previous = Some((raw_rad, 0.0));
            }
            Some((previous_rad, previous_velocity)) => {
                let before = self.position_rad;
                self.position_rad = keep * self.position_rad + take * (previous_rad + raw_rad);
                let velocity = if dt_s > 0.0 { (self.position_rad - before) / dt_s } else { 0.0 };
                self.velocity_rad_s = keep * self.velocity_rad_s + take * (previous_velocity + velocity);
                self.previous = Some((raw_rad, velocity));
            }
        }
        (self.position_rad, self.velocity_rad_s)
    }
}

/// Radians per encoder count: `333.3 / 65536` degrees.
pub const RAD_PER_COUNT: f64 = 333.3 / 65536.0 * std::f64::consts::PI / 180.0;

/// Joint angle of a position count from the hand.
pub fn counts_to_rad(counts: i16) -> f64 {
    f64::from(counts) * RAD_PER_COUNT
}

/// Position count of a joint angle (saturating at the `i16` range).
pub fn rad_to_counts(angle_rad: f64) -> i16 {
    (angle_rad / RAD_PER_COUNT).round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// Where a finger is mounted on the palm and how its joints are laid out (palm frame, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerGeometry {
    /// Mount position in the palm frame.
    pub mount_m: [f64; 3],
    /// Mount orientation as roll, pitch, yaw in degrees (applied x, then y, then z).
    pub mount_rpy_deg: [f64; 3],
    /// Offset of joint 1 from joint 0, of joint 2 from joint 1, of joint 3 from joint 2, and of
    /// the tip centre from joint 3, in the link frames.
    pub links_m: [[f64; 3]; 4],
    /// Joint axes in the link frames.
    pub axes: [[f64; 3]; 4],
    /// Fingertip sphere radius.
    pub tip_radius_m: f64,
}

const FINGER_LINKS: [[f64; 3]; 4] =
    [[0.0, 0.0, 0.0164], [0.0, 0.0, 0.054], [0.0, 0.0, 0.0384], [0.0, 0.0, 0.0267]];
const FINGER_AXES: [[f64; 3]; 4] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]];

/// Geometry of the index, middle, ring fingers and the thumb.
pub const FINGER_GEOMETRY: [FingerGeometry; 4] = [
    FingerGeometry {
        mount_m: [0.0, 0.0435, -0.001542],
        mount_rpy_deg: [-5.0, 0.0, 0.0],
        links_m: FINGER_LINKS,
        axes: FINGER_AXES,
        tip_radius_m: 0.012,
    },
    FingerGeometry {
        mount_m: [0.0, 0.0, 0.0007],
        mount_rpy_deg: [0.0, 0.0, 0.0],
        links_m: FINGER_LINKS,
        axes: FINGER_AXES,
        tip_radius_m: 0.012,
    },
    FingerGeometry {
        mount_m: [0.0, -0.0435, -0.001542],
        mount_rpy_deg: [5.0, 0.0, 0.0],
        links_m: FINGER_LINKS,
        axes: FINGER_AXES,
        tip_radius_m: 0.012,
    },
    FingerGeometry {
        mount_m: [-0.0182, 0.019333, -0.045987],
        mount_rpy_deg: [0.0, -95.0, -90.0],
        links_m: [[-0.027, 0.005, 0.0399], [0.0, 0.0, 0.0177], [0.0, 0.0, 0.0514], [0.0, 0.0, 0.0423]],
        axes: [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
        tip_radius_m: 0.012,
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_law_matches_the_firmware_and_clamps_to_pwm_limits() {
        // index j1: kp 4000, kd 200, limit 675
        let tau = pd_torque(1, 0.01, 0.0, 0.1, 0.0);
        assert!((tau - (4000.0 * 0.01 - 200.0 * 0.1) / 1200.0).abs() < 1e-12);
        assert_eq!(pd_torque(1, 1.0, 0.0, 0.0, 0.0), 675.0 / 1200.0);
        assert_eq!(pd_torque(12, -1.0, 1.0, 0.0, 0.0), -525.0 / 1200.0); // thumb j0
    }

    #[test]
    fn feed_forward_adds_to_the_pd_output_before_the_pwm_clamp() {
        // index j1 at its target, at rest: the torque is the feed-forward itself.
        assert!((pd_torque(1, 0.3, 0.3, 0.0, 0.2) - 0.2).abs() < 1e-12);
        // 0.01 rad short (40 PWM) plus 0.1 (120 PWM).
        assert!((pd_torque(1, 0.01, 0.0, 0.0, 0.1) - 160.0 / 1200.0).abs() < 1e-12);
        // A feed-forward that would take the motor past its limit stops at the limit.
        assert_eq!(pd_torque(1, 0.1, 0.0, 0.0, 0.5), 675.0 / 1200.0);
        // ... and one that opposes the error is not clamped away: 400 - 600 = -200 PWM.
        assert!((pd_torque(1, 0.1, 0.0, 0.0, -0.5) + 200.0 / 1200.0).abs() < 1e-12);
    }

    #[test]
    fn targets_are_clamped_to_joint_ranges() {
        let clamped = clamp_targets(&[10.0; JOINTS]);
        assert_eq!(clamped[0], 0.47);
        assert_eq!(clamped[13], 1.163);
        let clamped = clamp_targets(&[-10.0; JOINTS]);
        assert_eq!(clamped[12], 0.263);
        assert!(JOINT_SPECS.iter().all(|s| s.lower_rad < s.upper_rad));
        assert!(JOINT_SPECS[0].clamp(f64::NAN).is_finite());
    }

    #[test]
    fn counts_round_trip() {
        for angle in [-1.5, -0.2, 0.0, 0.3333, 1.7] {
            let back = counts_to_rad(rad_to_counts(angle));
            assert!((back - angle).abs() <= RAD_PER_COUNT / 2.0 + 1e-12);
        }
        assert!((counts_to_rad(16384) - 333.3 / 4.0 * std::f64::consts::PI / 180.0).abs() < 1e-9);
    }

    #[test]
    fn the_reference_filter_reads_a_joint_at_rest_one_percent_short_and_lags_a_moving_one() {
        let mut f = ReferenceFilter::default();
        let dt = 1.0 / CONTROL_HZ;
        let (p, v) = f.update(1.0, dt);
        assert!((p - 0.99).abs() < 1e-12 && v == 0.0, "{p} {v}");
        for _ in 0..200 {
            f.update(1.0, dt);
        }
        assert!((f.update(1.0, dt).0 - 0.99).abs() < 1e-9);
        // A ramp at 1 rad/s: the filtered position trails it by about two reads; the velocity,
        // filtered twice, settles at 0.99 x 0.99.
        let mut f = ReferenceFilter::default();
        let mut out = (0.0, 0.0);
        for i in 0..400 {
            out = f.update(f64::from(i) * dt, dt);
        }
        let truth = 399.0 * dt;
        assert!(out.0 < 0.99 * truth && out.0 > 0.99 * truth - 4.0 * dt, "{} vs {truth}", out.0);
        assert!((out.1 - 0.9801).abs() < 1e-6, "{}", out.1);
    }

    #[test]
    fn the_velocity_filter_converges_to_a_constant_speed() {
        let mut f = VelocityFilter::default();
        let dt = 1.0 / CONTROL_HZ;
        let mut v = 0.0;
        for i in 0..100 {
            v = f.update(0.5 * dt * f64::from(i), dt);
        }
        assert!((v - 0.5).abs() < 1e-6, "{v}");
    }
}
