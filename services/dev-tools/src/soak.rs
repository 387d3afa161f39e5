//! `soak`: a long evaluation (1000 trials by default) with every service in its own
//! process, sampling each process's memory and open files as it goes, so a leak shows as a
//! slope: what a lab running evaluations for hours needs to know before it does.
#![allow(clippy::disallowed_methods, reason = "a soak measures the machine over wall time")]

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_supervisor::SupervisorSettings;
use plotters::prelude::*;

/// A long closed-loop evaluation with the memory (RSS) and open file descriptors of every
/// service process sampled as it runs: a CSV of the samples, a PNG of the curves, and per
/// service the growth from the first tenth of the run to its end.
///
/// Trials cycle over the four trained bottles at -7.5 and +7.5 mm (inside every window: the
/// cap opens at the first flick, about 7 s of sim time a trial).
///
/// Examples:
///   blindswitch-dev soak                              # 1000 trials into soak/
///   blindswitch-dev soak --trials 80 --out /tmp/soak --no-record
///   blindswitch-dev soak --out soak --replot          # redraw soak/soak.png from its CSV
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct SoakArgs {
    /// Trials to run (rounded up to a multiple of 8: four bottles at two positions).
    #[arg(long, default_value_t = 1000)]
    trials: usize,
    /// The policy model file.
    #[arg(long, default_value = blindswitch_model::VARIANT_I)]
    model: PathBuf,
    /// Folder for the protocol, results database, recordings, samples and plot.
    #[arg(long, default_value = "soak")]
    out: PathBuf,
    /// Seconds between samples.
    #[arg(long, default_value_t = 2.0)]
    sample_s: f64,
    /// Leave the per-trial recordings off (they take about 0.45 MB a trial).
    #[arg(long)]
    no_record: bool,
    /// Run nothing: redraw the plot and the growth table from `<out>/samples.csv`.
    #[arg(long)]
    replot: bool,
}

/// One process's sample.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    rss_mb: f64,
    fds: usize,
    threads: usize,
}

pub async fn soak(bus: &BusArgs, args: SoakArgs) -> anyhow::Result<()> {
    if args.replot {
        let (series, pids, progress, wall_s) = read_samples(&args.out.join("samples.csv"))?;
        growth(&series, &pids, &progress);
        let png = args.out.join("soak.png");
        plot(&png, &series, wall_s)?;
        println!("{}: RSS (top) and open fds (bottom) against wall time", png.display());
        return Ok(());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    if !args.model.is_file() {
        bail!("--model {}: no such model file", args.model.display());
    }
    let reps = args.trials.div_ceil(8).max(1);
    let protocol = args.out.join("soak.toml");
    std::fs::write(
        &protocol,
        format!(
            "name = \"soak\"\nseed = 5000\n[limits]\ntrial_s = 90.0\n[classify]\nrest_speed_rad_s = 0.15\n\
             rest_hold_s = 1.0\nrest_window_s = 3.0\nobserve_s = 5.0\n[[set]]\nname = \"trained\"\n\
             objects = [\"trained-a\", \"trained-b\", \"trained-c\", \"trained-d\"]\n\
             positions_m = [-0.0075, 0.0075]\nrepetitions = {reps}\n"
        ),
    )
    .with_context(|| format!("cannot write {}", protocol.display()))?;
    let db = args.out.join("soak.sqlite");
    let planned = 8 * reps;

    let mut env_bus = bus.clone();
    env_bus.push_setting(&SupervisorSettings::override_recordings(&args.out.join("trials")));
    if args.no_record {
        env_bus.push_setting(&SupervisorSettings::override_record(false));
    }
    // The evaluation soaked is the user's own command, `blindswitch eval`, from the folder this
    // program was built into.
    let exe = std::env::current_exe().context("cannot find this program")?.with_file_name("blindswitch");
    if !exe.is_file() {
        bail!("{}: no blindswitch program beside this one (cargo build -p blindswitch)", exe.display());
    }
    let mut eval = tokio::process::Command::new(exe)
        .arg("eval")
        .arg("--models")
        .arg(&args.model)
        .arg("--protocol")
        .arg(&protocol)
        .arg("--db")
        .arg(&db)
        .envs(env_bus.to_env())
        .env("BS_LOG", "warn,zenoh=error")
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(args.out.join("eval.log"))?)
        .stderr(std::fs::File::create(args.out.join("eval.err"))?)
        .kill_on_drop(true)
        .spawn()
        .context("cannot start eval")?;
    let eval_pid = eval.id().context("eval exited at once")?;

    let csv_path = args.out.join("samples.csv");
    let mut csv = std::io::BufWriter::new(std::fs::File::create(&csv_path)?);
    writeln!(csv, "t_s,process,pid,rss_mb,fds,threads,trials_stored")?;
    let mut series: BTreeMap<String, Vec<Sample>> = BTreeMap::new();
    let mut pids: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut progress: Vec<(f64, usize)> = Vec::new();
    let pb = blindswitch_rig::progress::bar(planned, "soak");
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(args.sample_s.max(0.1));
    let status = loop {
        if let Some(status) = eval.try_wait()? {
            break status;
        }
        let t_s = t0.elapsed().as_secs_f64();
        let stored = blindswitch_results::store::stored_count(&db, None);
        progress.push((t_s, stored));
        pb.set_position(stored as u64);
        let mut tree = vec![(eval_pid, "eval".to_owned())];
        tree.extend(children_of(eval_pid).into_iter().map(|pid| (pid, process_name(pid))));
        for (pid, name) in tree {
            let Some(s) = sample(pid, t_s) else { continue };
            writeln!(csv, "{t_s:.1},{name},{pid},{:.2},{},{},{stored}", s.rss_mb, s.fds, s.threads)?;
            series.entry(name.clone()).or_default().push(s);
            let seen = pids.entry(name).or_default();
            if !seen.contains(&pid) {
                seen.push(pid);
            }
        }
        // Each round on disk: a soak cut short keeps its samples.
        csv.flush()?;
        tokio::time::sleep(period).await;
    };
    pb.finish_and_clear();
    csv.flush()?;
    let wall_s = t0.elapsed().as_secs_f64();

    let store = blindswitch_results::store::Store::open(&db)?;
    let rows = store.query(&Default::default())?;
    let integrity = store.integrity_check()?;
    let mut outcomes: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &rows {
        *outcomes.entry(r.outcome.name()).or_default() += 1;
    }
    println!(
        "soak: {} of {planned} trials stored in {:.1} min ({:.1} trials/min); eval {status}; database integrity: {integrity}",
        rows.len(),
        wall_s / 60.0,
        rows.len() as f64 / (wall_s / 60.0)
    );
    println!("outcomes: {}", outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "));
    let lost: u64 = rows.iter().map(|r| r.samples_lost).sum();
    let samples: u64 = rows.iter().map(|r| r.samples).sum();
    println!("samples judged: {samples}, lost: {lost}");
    growth(&series, &pids, &progress);
    let png = args.out.join("soak.png");
    plot(&png, &series, wall_s)?;
    println!(
        "{}: samples; {}: RSS (top) and open fds (bottom) against wall time",
        csv_path.display(),
        png.display()
    );
    if !status.success() {
        bail!("eval failed ({status}): see {}", args.out.join("eval.err").display());
    }
    Ok(())
}

/// Per process: RSS and fds at the end of the first tenth of the run (allocators, caches and
/// Zenoh's buffers fill up first) and at its end, and the RSS growth per 100 trials stored
/// meanwhile.
fn growth(
    series: &BTreeMap<String, Vec<Sample>>,
    pids: &BTreeMap<String, Vec<u32>>,
    progress: &[(f64, usize)],
) {
    println!(
        "{:<12} {:>5} {:>10} {:>10} {:>10} {:>12} {:>8} {:>8}",
        "process", "pids", "rss0 MB", "rss end MB", "rss max MB", "MB per 100 tr", "fds0", "fds end"
    );
    let trials_at = |t: f64| progress.iter().rev().find(|p| p.0 <= t).map_or(0, |p| p.1);
    for (name, s) in series {
        let Some(last) = s.last() else { continue };
        let warm = &s[(s.len() / 10).min(s.len() - 1)];
        let done = trials_at(last.t_s).saturating_sub(trials_at(warm.t_s)).max(1);
        let max = s.iter().map(|x| x.rss_mb).fold(0.0, f64::max);
        println!(
            "{name:<12} {:>5} {:>10.1} {:>10.1} {:>10.1} {:>12.2} {:>8} {:>8}",
            pids.get(name).map_or(0, Vec::len),
            warm.rss_mb,
            last.rss_mb,
            max,
            (last.rss_mb - warm.rss_mb) / done as f64 * 100.0,
            warm.fds,
            last.fds
        );
    }
}

/// Reads back a soak's `samples.csv` (for `--replot`): the series, the pids seen per process,
/// the trials stored over time and the wall time covered.
#[allow(clippy::type_complexity, reason = "the three things `growth` and `plot` take")]
fn read_samples(
    path: &Path,
) -> anyhow::Result<(BTreeMap<String, Vec<Sample>>, BTreeMap<String, Vec<u32>>, Vec<(f64, usize)>, f64)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut series, mut pids, mut progress) = (BTreeMap::new(), BTreeMap::new(), Vec::new());
    let mut wall_s: f64 = 0.0;
    let lines: Vec<&str> = text.lines().collect();
    for (n, line) in lines.iter().enumerate().skip(1) {
        // A soak cut short (or still running) may end in half a line.
        if n + 1 == lines.len() && !text.ends_with('\n') {
            break;
        }
        let f: Vec<&str> = line.split(',').collect();
        let [t, name, pid, rss, fds, threads, stored] = f.as_slice() else {
            bail!("{} line {}: expected 7 fields, found {}", path.display(), n + 1, f.len());
        };
        let bad = |what: &str| anyhow::anyhow!("{} line {}: {what} is not a number", path.display(), n + 1);
        let t_s: f64 = t.parse().map_err(|_| bad("t_s"))?;
        let s = Sample {
            t_s,
            rss_mb: rss.parse().map_err(|_| bad("rss_mb"))?,
            fds: fds.parse().map_err(|_| bad("fds"))?,
            threads: threads.parse().map_err(|_| bad("threads"))?,
        };
        let pid: u32 = pid.parse().map_err(|_| bad("pid"))?;
        series.entry((*name).to_owned()).or_insert_with(Vec::new).push(s);
        let seen = pids.entry((*name).to_owned()).or_insert_with(Vec::new);
        if !seen.contains(&pid) {
            seen.push(pid);
        }
        progress.push((t_s, stored.parse().map_err(|_| bad("trials_stored"))?));
        wall_s = wall_s.max(t_s);
    }
    Ok((series, pids, progress, wall_s))
}

/// Every live process whose parent is `pid`.
fn children_of(pid: u32) -> Vec<u32> {
    let parent = format!("PPid:\t{pid}\n");
    let Ok(dir) = std::fs::read_dir("/proc") else { return Vec::new() };
    dir.flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|c| std::fs::read_to_string(format!("/proc/{c}/status")).is_ok_and(|s| s.contains(&parent)))
        .collect()
}

/// A service process's name from its command line (`blindswitch service world` -> world).
fn process_name(pid: u32) -> String {
    let cmdline = std::fs::read_to_string(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<&str> = cmdline.split('\0').collect();
    args.iter()
        .position(|a| *a == "service")
        .and_then(|i| args.get(i + 1))
        .map_or_else(|| format!("pid{pid}"), |s| (*s).to_owned())
}

fn sample(pid: u32, t_s: f64) -> Option<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<f64> {
        status.lines().find(|l| l.starts_with(name))?.split_whitespace().nth(1)?.parse().ok()
    };
    let rss_kb = field("VmRSS:")?;
    let threads = field("Threads:").unwrap_or(0.0) as usize;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count());
    Some(Sample { t_s, rss_mb: rss_kb / 1024.0, fds, threads })
}

/// One colour per process, in the order of the legend printed.
const COLOURS: [RGBColor; 8] = [
    RGBColor(200, 30, 30),
    RGBColor(30, 90, 200),
    RGBColor(20, 150, 80),
    RGBColor(230, 140, 0),
    RGBColor(140, 60, 190),
    RGBColor(90, 90, 90),
    RGBColor(0, 170, 190),
    RGBColor(190, 60, 120),
];

/// Two charts against wall time: each process's RSS (top) and its open file descriptors
/// (bottom), one colour per process, with a legend.
fn plot(png: &Path, series: &BTreeMap<String, Vec<Sample>>, wall_s: f64) -> anyhow::Result<()> {
    use blindswitch_figures as fig;
    fig::init()?;
    let root = BitMapBackend::new(png, (1200, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let (head, body) = root.split_vertically(40);
    head.draw(&Text::new(
        format!("soak: every service's memory and open files over {:.0} min", wall_s / 60.0),
        (14, 10),
        fig::title(),
    ))?;
    let panels = body.split_evenly((2, 1));
    let all = || series.values().flatten();
    let rss_max = all().map(|s| s.rss_mb).fold(1.0, f64::max) * 1.1;
    let fds_max = all().map(|s| s.fds as f64).fold(1.0, f64::max) * 1.1;
    let minutes = wall_s.max(1.0) / 60.0;
    for (k, (panel, (what, top))) in
        panels.iter().zip([("resident memory (MB)", rss_max), ("open file descriptors", fds_max)]).enumerate()
    {
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..minutes, 0.0..top)?;
        blindswitch_figures::axes(&mut chart, Some("wall time (min)"), what)?;
        for (i, (name, s)) in series.iter().enumerate() {
            let c = COLOURS[i % COLOURS.len()];
            let value = |p: &Sample| if k == 0 { p.rss_mb } else { p.fds as f64 };
            chart
                .draw_series(LineSeries::new(s.iter().map(|p| (p.t_s / 60.0, value(p))), c.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        }
        blindswitch_figures::legend(
            &mut chart,
            if k == 0 { SeriesLabelPosition::MiddleRight } else { SeriesLabelPosition::LowerRight },
        )?;
    }
    root.present()?;
    Ok(())
}
