//! The simulated rig in one place: the world with its two drivers, the hand driver ticking on
//! it every `steps_per_control` physics steps and the tactile driver reading its skin, as world
//! hosts it. Tests and world drive the hand and read the skin through here, with the same
//! driver code the real devices use (`HandDevice` and `TactileDevice` are the world's).

use blindswitch_drivers::{HandDriver, HandDriverConfig, HandOutput, TactileDriver};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::{CommandMode, HandCommand, TactileFrame};

use crate::world::{SimError, World, WorldConfig};

/// The world and its drivers, stepped together in sim time.
#[derive(Debug)]
pub struct Rig {
    world: World,
    driver: HandDriver,
    skin: TactileDriver,
    config: WorldConfig,
    steps: u64,
    last: Option<HandOutput>,
}

impl Rig {
    /// A rig on `world`.
    pub fn new(world: World, config: WorldConfig, driver: HandDriverConfig) -> Self {
        Self {
            world,
            driver: HandDriver::new(driver),
            skin: TactileDriver::new(),
            config,
            steps: 0,
            last: None,
        }
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The world, to reset it or to drive its devices from outside (the emulated rig).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Sim time since the last reset, in nanoseconds.
    pub fn time_ns(&self) -> u64 {
        self.world.time_ns()
    }

    /// Puts the world back to its start (see [`World::reset`]) and forgets every command. The
    /// driver reads the hand once, so the state at time 0 can be published at once.
    pub fn reset(&mut self, slide_offset_m: f64, seed: u64) -> Result<(), SimError> {
        self.world.reset(slide_offset_m, seed)?;
        self.driver.reset();
        self.steps = 0;
        self.last = Some(self.driver.tick(&mut self.world).map_err(|e| SimError::Device(e.to_string()))?);
        Ok(())
    }

    /// Reads the hand once without stepping (a rig that has not stepped yet has no state).
    pub fn prime(&mut self) -> Result<(), SimError> {
        if self.last.is_none() {
            self.last = Some(self.driver.tick(&mut self.world).map_err(|e| SimError::Device(e.to_string()))?);
        }
        Ok(())
    }

    /// Hands a command to the driver, now.
    pub fn command(&mut self, command: &HandCommand) {
        self.driver.command(command, self.world.time_ns());
    }

    /// Commands position targets (the driver clamps them and interpolates).
    pub fn set_targets(&mut self, targets_rad: &[f64; JOINTS]) {
        self.command(&HandCommand {
            mode: CommandMode::Position,
            target_rad: *targets_rad,
            ..Default::default()
        });
    }

    /// Commands the hand to hold where it is.
    pub fn hold(&mut self) {
        self.command(&HandCommand { mode: CommandMode::Hold, ..Default::default() });
    }

    /// The targets the driver's PD loop follows now.
    pub fn targets(&self) -> [f64; JOINTS] {
        self.driver.targets()
    }

    /// One physics step; the driver ticks on every `steps_per_control`-th.
    pub fn step(&mut self) -> Result<(), SimError> {
        if self.steps % u64::from(self.config.steps_per_control) == 0 {
            let out = self.driver.tick(&mut self.world).map_err(|e| SimError::Device(e.to_string()))?;
            self.last = Some(out);
        }
        self.world.step();
        self.steps += 1;
        Ok(())
    }

    /// Steps for `duration_ns` of sim time.
    pub fn advance(&mut self, duration_ns: u64) -> Result<(), SimError> {
        let end = self.time_ns() + duration_ns;
        while self.time_ns() < end {
            self.step()?;
        }
        Ok(())
    }

    /// The skin's frame now, through the tactile driver.
    pub fn read_skin(&mut self) -> Result<TactileFrame, SimError> {
        self.skin.read(&mut self.world).map_err(|e| SimError::Device(e.to_string()))
    }

    /// The driver's newest tick (positions, filtered velocities, torques), if it ticked yet.
    pub fn hand(&self) -> Option<&HandOutput> {
        self.last.as_ref()
    }
}
