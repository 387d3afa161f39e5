use blindswitch_allegro::{clamp_targets, pd_torque, ReferenceFilter, VelocityFilter};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::{CommandMode, HandCommand, HandState};

use crate::{DeviceError, HandDevice};

/// How the hand driver follows commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandDriverConfig {
    /// A new target is reached by linear interpolation over this long (the command period).
    pub interpolation_ns: u64,
    /// With no command for this long the hand holds where it is, until the next command.
    pub command_timeout_ns: u64,
    /// What the driver does to the positions it reads before it uses and publishes them.
    pub position_filter: PositionFilter,
}

impl Default for HandDriverConfig {
    fn default() -> Self {
        Self {
            interpolation_ns: 100_000_000,
            command_timeout_ns: 300_000_000,
            position_filter: PositionFilter::None,
        }
    }
}

/// How the hand driver treats the positions it reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PositionFilter {
    /// Positions as read; the velocity from a first-order low-pass over their difference.
    #[default]
    None,
    /// The reference ROS driver's low-pass on positions and velocities
    /// ([`blindswitch_allegro::ReferenceFilter`]): 1% short at rest, two reads behind.
    Reference,
}

/// What one control tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandOutput {
    /// Device time of the tick, in nanoseconds.
    pub stamp_ns: u64,
    /// Joint positions read, in radians.
    pub position_rad: [f64; JOINTS],
    /// Filtered joint velocities, in radians per second.
    pub velocity_rad_s: [f64; JOINTS],
    /// Torques written, in normalised units.
    pub torque: [f64; JOINTS],
    /// True while the watchdog holds the hand because commands stopped.
    pub holding: bool,
}

impl HandOutput {
    /// The tick as a `HandState` message (header left for the publisher).
    pub fn to_message(&self) -> HandState {
        HandState {
            stamp_ns: self.stamp_ns,
            position_rad: self.position_rad,
            velocity_rad_s: self.velocity_rad_s,
            torque: self.torque,
            ..Default::default()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Following interpolated targets.
    Follow,
    /// Holding `targets` (a hold command, or the watchdog).
    Hold { watchdog: bool },
    /// No torque.
    Relax,
}

/// The hand driver: runs the firmware PD loop on interpolated, clamped targets plus the
/// commands' interpolated feed-forward torque, and holds the hand still (with no feed-forward)
/// when commands stop arriving.
#[derive(Debug, Clone)]
pub struct HandDriver {
    config: HandDriverConfig,
    filters: [VelocityFilter; JOINTS],
    reference: [ReferenceFilter; JOINTS],
    from_rad: [f64; JOINTS],
    to_rad: [f64; JOINTS],
    from_ns: u64,
    targets_rad: [f64; JOINTS],
    from_effort: [f64; JOINTS],
    to_effort: [f64; JOINTS],
    effort: [f64; JOINTS],
    last_command_ns: Option<u64>,
    last_tick_ns: Option<u64>,
    mode: Mode,
    output: Option<HandOutput>,
}

impl HandDriver {
    /// A driver that holds the hand where it finds it until the first command.
    pub fn new(config: HandDriverConfig) -> Self {
        Self {
            config,
            filters: [VelocityFilter::default(); JOINTS],
            reference: [ReferenceFilter::default(); JOINTS],
            from_rad: [0.0; JOINTS],
            to_rad: [0.0; JOINTS],
            from_ns: 0,
            targets_rad: [0.0; JOINTS],
            from_effort: [0.0; JOINTS],
            to_effort: [0.0; JOINTS],
            effort: [0.0; JOINTS],
            last_command_ns: None,
            last_tick_ns: None,
            mode: Mode::Hold { watchdog: true },
            output: None,
        }
    }

    /// Takes a command received at device time `now_ns`. Position targets are clamped to the
    /// joint limits and approached over the interpolation time; the feed-forward torque moves
    /// to the command's over the same time (a step of torque would jerk the finger).
    pub fn command(&mut self, command: &HandCommand, now_ns: u64) {
        self.last_command_ns = Some(now_ns);
        match command.mode {
            CommandMode::Position => {
                if self.output.is_none() {
                    // No reading yet: start from the target itself rather than from zero.
                    self.targets_rad = clamp_targets(&command.target_rad);
                }
                self.from_rad = self.targets_rad;
                self.to_rad = clamp_targets(&command.target_rad);
                self.from_effort = self.effort;
                self.to_effort = command.effort;
                self.from_ns = now_ns;
                self.mode = Mode::Follow;
            }
            CommandMode::Hold => {
                if !matches!(self.mode, Mode::Hold { .. }) {
                    self.hold_here();
                }
                self.mode = Mode::Hold { watchdog: false };
            }
            CommandMode::Relax => {
                self.effort = [0.0; JOINTS];
                self.mode = Mode::Relax;
            }
        }
    }

    fn hold_here(&mut self) {
        if let Some(out) = &self.output {
            self.targets_rad = clamp_targets(&out.position_rad);
        }
        self.effort = [0.0; JOINTS];
    }

    /// Forgets every command and filter state (a reset of the world).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// One control tick: read the joints, run the watchdog, interpolate, PD, write torques.
    pub fn tick<D: HandDevice + ?Sized>(&mut self, device: &mut D) -> Result<HandOutput, DeviceError> {
        let mut reading = device.read_joints()?;
        let now = reading.stamp_ns;
        let dt_s = self.last_tick_ns.map(|t| now.saturating_sub(t) as f64 * 1e-9).unwrap_or(0.0);
        self.last_tick_ns = Some(now);
        let velocity: [f64; JOINTS] = match self.config.position_filter {
            PositionFilter::None => {
                std::array::from_fn(|j| self.filters[j].update(reading.position_rad[j], dt_s))
            }
            PositionFilter::Reference => std::array::from_fn(|j| {
                let (position, velocity) = self.reference[j].update(reading.position_rad[j], dt_s);
                reading.position_rad[j] = position;
                velocity
            }),
        };
        if self.output.is_none() && self.last_command_ns.is_none() {
            self.targets_rad = clamp_targets(&reading.position_rad);
        }
        let stale =
            self.last_command_ns.is_none_or(|t| now.saturating_sub(t) > self.config.command_timeout_ns);
        if stale && !matches!(self.mode, Mode::Hold { .. }) {
            self.targets_rad = clamp_targets(&reading.position_rad);
            self.effort = [0.0; JOINTS];
            self.mode = Mode::Hold { watchdog: true };
        }
        if self.mode == Mode::Follow {
            let a = if self.config.interpolation_ns == 0 {
                1.0
            } else {
                (now.saturating_sub(self.from_ns) as f64 / self.config.interpolation_ns as f64).min(1.0)
            };
            self.targets_rad =
                std::array::from_fn(|j| self.from_rad[j] + a * (self.to_rad[j] - self.from_rad[j]));
            self.effort =
                std::array::from_fn(|j| self.from_effort[j] + a * (self.to_effort[j] - self.from_effort[j]));
        }
        let torque: [f64; JOINTS] = match self.mode {
            Mode::Relax => [0.0; JOINTS],
            _ => std::array::from_fn(|j| {
                pd_torque(j, self.targets_rad[j], reading.position_rad[j], velocity[j], self.effort[j])
            }),
        };
        device.write_torques(&torque)?;
        let output = HandOutput {
            stamp_ns: now,
            position_rad: reading.position_rad,
            velocity_rad_s: velocity,
            torque,
            holding: self.mode == Mode::Hold { watchdog: true },
        };
        self.output = Some(output);
        Ok(output)
    }

    /// The newest tick's output.
    pub fn output(&self) -> Option<&HandOutput> {
        self.output.as_ref()
    }

    /// The targets the PD loop follows now.
    pub fn targets(&self) -> [f64; JOINTS] {
        self.targets_rad
    }
}
