//! `sim`: the simulated rig from the command line: reset it, take a picture of it.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{control, open_session};
use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::control::{ResetRequest, WORLD_RESET};
use blindswitch_sim::{Catalog, Rig, Scene, World, WorldConfig};

/// The simulated rig.
///
/// Examples:
///   blindswitch sim reset --object untrained-e --offset 0.01 --seed 3
///   blindswitch sim snapshot --object trained-a --pose flick --out scene.png
///   blindswitch sim objects
///   blindswitch sim objects --windows --catalog deploy/objects/stress.toml
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct SimArgs {
    #[command(subcommand)]
    command: SimCommand,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Pose {
    /// Fingers just off the bottle (where a reset leaves the hand).
    PreGrasp,
    /// Fingers pressing on the bottle, thumb parked.
    Grasp,
    /// The end of a flick: the thumb swept outward along the bottle.
    Flick,
    /// Grasping with the finger base joints turned (sliding the bottle).
    Slide,
}

#[derive(Debug, clap::Subcommand)]
enum SimCommand {
    /// Reset the running world to a bottle, slide offset and seed.
    Reset {
        /// Catalog name of the bottle.
        #[arg(long, default_value = "trained-a")]
        object: String,
        /// Slide offset from the openable window's centre, in metres.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        offset: f64,
        /// Seed of the sensor noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Write a PNG of a simulated scene (front and side view), offline: no bus needed. Rendered
    /// by MuJoCo (offscreen on EGL; Mesa's software renderer on a machine without a GPU), or,
    /// where no EGL is installed or with --drawing, drawn from the geoms' outlines.
    Snapshot {
        /// Catalog name of the bottle.
        #[arg(long, default_value = "trained-a")]
        object: String,
        /// Slide offset from the openable window's centre, in metres.
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        offset: f64,
        /// Posture the hand is driven to before the picture.
        #[arg(long, value_enum, default_value_t = Pose::Grasp)]
        pose: Pose,
        /// The PNG to write.
        #[arg(long, default_value = "scene.png")]
        out: PathBuf,
        /// Draw the geoms' outlines instead of rendering with MuJoCo.
        #[arg(long)]
        drawing: bool,
    },
    /// List the object catalog.
    Objects {
        /// Also find each bottle's openable window by trying flicks (a few seconds a bottle).
        #[arg(long)]
        windows: bool,
    },
}

pub async fn sim(bus: &BusArgs, args: SimArgs) -> anyhow::Result<()> {
    match args.command {
        SimCommand::Reset { object, offset, seed } => {
            let profile = bus.profile()?;
            let session = open_session(&profile, "sim reset").await?;
            let request = ResetRequest { object, slide_offset_m: offset, seed };
            let reply =
                control::ask(&session, &profile.rig, WORLD_RESET, &request, Duration::from_secs(10)).await?;
            println!("{}", serde_json::to_string(&reply)?);
            let _ = session.close().await;
            Ok(())
        }
        SimCommand::Snapshot { object, offset, pose, out, drawing } => snapshot(
            &Catalog::of_rig(bus.profile()?.catalog.as_deref())?,
            &object,
            offset,
            pose,
            &out,
            drawing,
        ),
        SimCommand::Objects { windows } => {
            let profile = bus.profile()?;
            let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
            // The window is the rig's hand's: backlash and friction move it.
            let build: blindswitch_sim::HandBuild = profile.section("world")?;
            let hand = build.imperfections().context("rig profile [world]")?;
            print!(
                "{:<14} {:<9} {:<8} {:>8} {:>8} {:>5} {:>5} {:>8} {:>7} {:>8} {:>6}",
                "NAME",
                "SET",
                "SHAPE",
                "HALF_H_M",
                "HALF_W_M",
                "TAPER",
                "CAP",
                "LENGTH_M",
                "MASS_KG",
                "FRICTION",
                "LID_N"
            );
            println!("{}", if windows { "  WINDOW_MM" } else { "" });
            for b in &catalog.bottles {
                let set = if b.trained { "trained" } else { "untrained" };
                print!(
                    "{:<14} {set:<9} {:<8} {:>8.3} {:>8.3} {:>5.2} {:>5.2} {:>8.3} {:>7.2} {:>8.2} {:>6.2}",
                    b.name,
                    format!("{:?}", b.shape).to_lowercase(),
                    b.radius_m,
                    b.half_width(),
                    b.taper,
                    b.cap_scale,
                    b.length_m,
                    b.mass_kg,
                    b.friction,
                    b.lid_force_n
                );
                if windows {
                    let [lo, hi] = Scene::for_hand(b, &hand, build.position_filter)
                        .with_context(|| format!("cannot place bottle {:?}", b.name))?
                        .placement
                        .window_m;
                    print!("  {:+.1}..{:+.1}", lo * 1e3, hi * 1e3);
                }
                println!();
            }
            Ok(())
        }
    }
}

fn snapshot(
    catalog: &Catalog,
    object: &str,
    offset: f64,
    pose: Pose,
    out: &std::path::Path,
    drawing: bool,
) -> anyhow::Result<()> {
    let bottle = catalog.get(object).with_context(|| format!("--object {object:?} is not in the catalog"))?;
    let scene = Scene::new(bottle)?;
    let placement = scene.placement.clone();
    let world = World::with_scene(scene, offset, 0)?;
    let mut rig = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
    let drive = |rig: &mut Rig, target: [f64; 16]| -> anyhow::Result<()> {
        for _ in 0..6 {
            rig.set_targets(&target);
            rig.advance(blindswitch_schemas::timing::TICK_NS)?;
        }
        Ok(())
    };
    match pose {
        Pose::PreGrasp => rig.advance(300_000_000)?,
        Pose::Grasp => drive(&mut rig, placement.grasp_rad)?,
        Pose::Slide => {
            drive(&mut rig, placement.grasp_rad)?;
            drive(&mut rig, placement.with_base(0.25))?;
        }
        Pose::Flick => {
            drive(&mut rig, placement.grasp_rad)?;
            for key in &placement.flick()[..4] {
                drive(&mut rig, *key)?;
            }
        }
    }
    let state = rig.world().bottle().context("the scene has no bottle")?;
    let title = format!(
        "{object} at slide {:+.1} mm, pose {pose:?}, lid {:.2} rad ({})",
        1e3 * state.slide_offset_m,
        state.lid_angle_rad,
        if state.opened { "open" } else { "closed" }
    );
    let how = if drawing {
        blindswitch_sim::snapshot::write_png(rig.world(), out, &title)?;
        "drawn"
    } else {
        match blindswitch_sim::snapshot::render_png(rig.world(), out, &title) {
            Ok(()) => "rendered by MuJoCo",
            Err(e) => {
                eprintln!("{e}; drawing the outlines instead (install libegl1 and libegl-mesa0 to render)");
                blindswitch_sim::snapshot::write_png(rig.world(), out, &title)?;
                "drawn"
            }
        }
    };
    println!(
        "{} ({how}): {object} at slide {:+.4} m, lid {:.2} rad ({})",
        out.display(),
        state.slide_offset_m,
        state.lid_angle_rad,
        if state.opened { "open" } else { "closed" }
    );
    Ok(())
}
