//! Helpers for the cross-service tests: start `blindswitch` processes on an isolated rig (its
//! own rig id and hub port), read their output, stop them.

#![allow(clippy::expect_used, reason = "test support: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The `blindswitch` binary of this build (tests live in target/<profile>/deps/).
pub fn blindswitch_bin() -> PathBuf {
    built_bin("blindswitch")
}

/// The `blindswitch-dev` binary (benchmarks, fuzzing, soak) of the same build.
pub fn dev_bin() -> PathBuf {
    built_bin("blindswitch-dev")
}

fn built_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let bin = dir.join(name);
    assert!(bin.exists(), "{} is missing: run `cargo build --workspace` before the tests", bin.display());
    bin
}

/// A model file shipped in the repository's `models/`.
pub fn shipped_model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("models").join(format!("{name}.safetensors"))
}

/// A file of the repository.
pub fn repo_path(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

/// A TCP port nobody listens on now (the OS picks it).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("a free port").local_addr().expect("addr").port()
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").expect("a free port").local_addr().expect("addr").port()
}

/// An isolated rig: unique id, own hub port, own folder and profile file.
pub struct TestRig {
    /// The rig id.
    pub id: String,
    /// The hub endpoint.
    pub hub: String,
    /// A temporary folder the rig's files go to.
    pub dir: tempfile::TempDir,
    /// A profile file: the sim profile with the recorder writing into `dir`.
    pub profile: PathBuf,
}

impl TestRig {
    /// A new rig; `flush_interval_ms` is the recorder's.
    pub fn new(name: &str, flush_interval_ms: u64) -> Self {
        Self::with_profile(name, flush_interval_ms, "sim", &["world", "recorder"], "deadline_ms = 1000\n", "")
    }

    /// The emulated rig: the world's hand on cannelloni UDP and its skin as a XELA server
    /// (free ports; the server writes the oldest, hex format), read and driven by the driver
    /// services, in wall time, with the shipped emulated calibration; its world's hand is the
    /// perfect one, and so is the one the operator's teacher fits its postures on.
    pub fn emulated(name: &str) -> Self {
        let (can, xela) = (free_udp_port(), free_port());
        Self::with_profile(
            name,
            200,
            "wall",
            &["world", "hand", "tactile", "recorder"],
            &format!(
                "pace = \"wall\"\ndevices = \"emulated\"\ncan_listen = \"127.0.0.1:{can}\"\n\
                 xela_listen = \"127.0.0.1:{xela}\"\nxela_format = \"1.7.6\"\n"
            ),
            &format!(
                "[hand]\nbus = \"cannelloni:127.0.0.1:{can}\"\n[tactile]\nurl = \"ws://127.0.0.1:{xela}\"\n\
                 [calibration]\nhand = {:?}\nskin = {:?}\n\
                 [teacher]\njudge = \"operator\"\nslide_until_aligned = true\n",
                repo_path("deploy/calibration/emu0/zero.yaml").display().to_string(),
                repo_path("deploy/calibration/emu0/skin.json").display().to_string(),
            ),
        )
    }

    /// The sim rig on a secured bus: a CA and every identity's certificate made by
    /// `blindswitch certs init` in `<dir>/tls`, TLS endpoints, the hub's access control on.
    /// Tools present the operator's certificate unless `--identity` says otherwise.
    pub fn secure(name: &str) -> Self {
        let mut rig = Self::new(name, 200);
        let tls = rig.tls_dir();
        // Certificates name their rig (`policy@<name>`): made for this one.
        let out = Command::new(blindswitch_bin())
            .args(["--rig-id", name, "certs", "init", "--dir"])
            .arg(&tls)
            .stdin(Stdio::null())
            .output()
            .expect("run blindswitch certs init");
        assert!(out.status.success(), "certs init failed: {}", String::from_utf8_lossy(&out.stderr));
        let text = std::fs::read_to_string(&rig.profile).expect("read profile");
        let text = text
            .replace("tcp/", "tls/")
            .replace("mode = \"peer\"", "mode = \"client\"")
            .replace("[hub]\n", &format!("[zenoh.tls]\ndir = {:?}\n[hub]\n", tls.display().to_string()));
        std::fs::write(&rig.profile, text).expect("write profile");
        rig.hub = rig.hub.replace("tcp/", "tls/");
        rig
    }

    /// Where [`TestRig::secure`] keeps the rig's certificates.
    pub fn tls_dir(&self) -> PathBuf {
        self.dir.path().join("tls")
    }

    fn with_profile(
        name: &str,
        flush_interval_ms: u64,
        clock: &str,
        services: &[&str],
        world: &str,
        extra: &str,
    ) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let port = free_port();
        let hub = format!("tcp/127.0.0.1:{port}");
        let profile = dir.path().join("rig.toml");
        let services = services.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ");
        let text = format!(
            "rig = \"{name}\"\nclock = \"{clock}\"\nservices = [{services}]\n\
             [zenoh]\nmode = \"peer\"\nconnect = [\"{hub}\"]\nlisten = [\"tcp/127.0.0.1:0\"]\n\
             [hub]\nlisten = [\"{hub}\"]\n\
             [world]\nobject = \"trained-a\"\n{world}\
             [recorder]\ndir = \"{}\"\nflush_interval_ms = {flush_interval_ms}\nchunk_bytes = 4194304\ncompression = \"zstd\"\n\
             [encoder]\nmodel = \"{model}\"\n[policy]\nmodel = \"{model}\"\n\
             [supervisor]\ndb = \"{}\"\nrecordings = \"{}\"\npolicy_wait_s = 60.0\n{extra}",
            dir.path().join("recordings").display(),
            dir.path().join("results.sqlite").display(),
            dir.path().join("trials").display(),
            model = shipped_model("variant-i").display(),
        );
        std::fs::write(&profile, text).expect("write profile");
        Self { id: name.to_owned(), hub, dir, profile }
    }

    /// A protocol file in the rig's folder: `trials` as (bottle, offset) pairs, one set each,
    /// one repetition, `trial_s` the trial limit.
    pub fn protocol(&self, name: &str, trials: &[(&str, f64)], trial_s: f64) -> PathBuf {
        let mut text = format!(
            "name = \"{name}\"\nseed = 7\n[limits]\ntrial_s = {trial_s:?}\n[classify]\nrest_speed_rad_s = 0.15\n\
             rest_hold_s = 1.0\nrest_window_s = 3.0\nobserve_s = 5.0\n"
        );
        for (object, offset) in trials {
            text.push_str(&format!(
                "[[set]]\nname = \"trained\"\nobjects = [\"{object}\"]\npositions_m = [{offset}]\nrepetitions = 1\n"
            ));
        }
        let path = self.dir.path().join(format!("{name}.toml"));
        std::fs::write(&path, text).expect("write protocol");
        path
    }

    /// A `blindswitch` command on this rig.
    pub fn command(&self, args: &[&str]) -> Command {
        self.command_of(&blindswitch_bin(), args)
    }

    /// A command of `program` (`blindswitch` or `blindswitch-dev`) on this rig.
    fn command_of(&self, program: &Path, args: &[&str]) -> Command {
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env("BS_RIG", &self.profile)
            .env_remove("BS_RIG_ID")
            .env_remove("BS_ZENOH_CONNECT")
            .env_remove("BS_HUB_LISTEN")
            .env_remove("BS_TLS_DIR")
            .env_remove("BS_IDENTITY")
            .env_remove("BS_INSECURE_OPEN_BUS")
            .env("BS_LOG", "info,zenoh=error")
            .stdin(Stdio::null());
        cmd
    }

    /// Starts a long-running command with its stdout readable line by line.
    pub fn spawn(&self, args: &[&str]) -> Proc {
        let mut child = self
            .command(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start blindswitch");
        let stdout = child.stdout.take().expect("stdout");
        Proc { child, lines: lines_of(stdout) }
    }

    /// Runs a command to completion and returns its stdout; panics on failure.
    pub fn run(&self, args: &[&str]) -> String {
        Self::finish(self.command(args), "blindswitch", args)
    }

    /// [`TestRig::run`] for a `blindswitch-dev` command (a benchmark).
    pub fn run_dev(&self, args: &[&str]) -> String {
        Self::finish(self.command_of(&dev_bin(), args), "blindswitch-dev", args)
    }

    fn finish(mut command: Command, program: &str, args: &[&str]) -> String {
        let out = command.stderr(Stdio::inherit()).output().unwrap_or_else(|e| panic!("run {program}: {e}"));
        assert!(out.status.success(), "{program} {args:?} failed: {}", out.status);
        String::from_utf8(out.stdout).expect("utf-8 output")
    }

    /// `topic pub hand/command`: `count` commands of `mode` (0 position, 1 hold) with every
    /// target at `target_rad`, at 50 Hz, presenting `identity` on a secured rig.
    pub fn publish_commands(
        &self,
        identity: Option<&str>,
        mode: u8,
        target_rad: f64,
        count: u32,
    ) -> std::process::Output {
        let command = serde_json::json!({
            "stamp_ns": 0, "seq": 0, "source": "", "mode": mode, "target_rad": vec![target_rad; 16],
        })
        .to_string();
        let count = count.to_string();
        let mut args = Vec::new();
        if let Some(identity) = identity {
            args.extend(["--identity", identity]);
        }
        args.extend(["topic", "pub", "hand/command", "--json", &command, "--count", &count, "--rate", "50"]);
        self.command(&args).stderr(Stdio::inherit()).output().expect("run blindswitch topic pub")
    }

    /// The closed loop, each service its own process: hub, world, supervisor, encoder and
    /// the policy with `model`; returns once all are live (the processes in that order).
    pub fn start_loop(&self, model: &Path) -> Vec<Proc> {
        let mut procs = vec![self.spawn(&["hub"])];
        for name in ["world", "supervisor", "encoder"] {
            procs.push(self.spawn(&["service", name]));
        }
        let set = format!("policy.model={:?}", model.display().to_string());
        procs.push(self.spawn(&["--set", &set, "service", "policy"]));
        for name in ["world", "supervisor", "encoder", "policy"] {
            self.wait_live(name);
        }
        procs
    }

    /// Live services of the rig, from `blindswitch services --json`.
    pub fn live_services(&self) -> Vec<(String, serde_json::Value)> {
        let out = self.run(&["services", "--json"]);
        let list: Vec<serde_json::Value> = serde_json::from_str(out.trim()).expect("services JSON");
        list.into_iter()
            .map(|v| (v["service"].as_str().unwrap_or_default().to_owned(), v["stats"].clone()))
            .collect()
    }

    /// Waits until `service` is live, returning its stats.
    pub fn wait_live(&self, service: &str) -> serde_json::Value {
        wait_for(Duration::from_secs(10), || {
            self.live_services().into_iter().find(|(n, _)| n == service).map(|(_, s)| s)
        })
        .unwrap_or_else(|| panic!("{service} did not come up"))
    }
}

#[allow(
    clippy::disallowed_methods,
    reason = "a child's whole stdout is kept for the test: a bounded channel would block the child once a test stops reading"
)]
fn lines_of(stdout: ChildStdout) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// A running process; killed when dropped.
pub struct Proc {
    /// The process.
    pub child: Child,
    /// Its stdout lines.
    pub lines: mpsc::Receiver<String>,
}

impl Proc {
    /// A process started elsewhere (not a `blindswitch` command), its stdout read line by line.
    pub fn from_child(child: Child, stdout: ChildStdout) -> Self {
        Self { child, lines: lines_of(stdout) }
    }

    /// The next stdout line that satisfies `pred`, within `timeout`.
    pub fn line_where(&self, timeout: Duration, pred: impl Fn(&str) -> bool) -> Option<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            match self.lines.recv_timeout(left) {
                Ok(line) if pred(&line) => return Some(line),
                Ok(_) => {}
                Err(_) => return None,
            }
        }
    }

    /// Sends SIGTERM and waits for the process to exit; true if it exited successfully.
    pub fn terminate(&mut self) -> bool {
        signal(self.child.id(), "TERM");
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("process {} did not stop on SIGTERM", self.child.id());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends a signal (`TERM`, `KILL`) to a process.
pub fn signal(pid: u32, name: &str) {
    let status = Command::new("kill").arg(format!("-{name}")).arg(pid.to_string()).status().expect("kill");
    assert!(status.success(), "kill -{name} {pid} failed");
}

/// Polls `f` every 20 ms until it returns `Some`, or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The one `.mcap` file in a folder.
pub fn only_recording(dir: &Path) -> PathBuf {
    let files: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "expected one recording in {}: {files:?}", dir.display());
    files[0].clone()
}

/// `(subtask, start, end)` rows of a JSON list of segments, reading the given keys: a
/// sidecar's `timeline` (`start_ns`, `end_ns`) or a manifest's `segments` (`start`, `end`).
pub fn segment_rows(list: &serde_json::Value, start: &str, end: &str) -> Vec<(String, u64, u64)> {
    list.as_array()
        .expect("a list of segments")
        .iter()
        .map(|s| {
            let field = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("segment without {k}: {s}"));
            (s["subtask"].as_str().expect("subtask").to_owned(), field(start), field(end))
        })
        .collect()
}

/// A HandState as JSON, with every position set to `position`.
pub fn hand_state_json(position: f64) -> String {
    serde_json::json!({
        "stamp_ns": 0, "seq": 0, "source": "",
        "position_rad": vec![position; 16], "velocity_rad_s": vec![0.0; 16], "torque": vec![0.0; 16],
    })
    .to_string()
}

/// The check that a policy stops commanding once the supervisor of its trial is killed, for
/// any policy `start_policy` puts on `rig` (the Rust service, the Python host): hub, world in
/// wall time (so the trial still runs when its supervisor dies; in lockstep it could end
/// first), supervisor and encoder, a one-trial evaluation, the supervisor killed once the
/// policy has commanded, and then no more commands.
pub fn assert_policy_stops_when_its_supervisor_is_killed(rig: &TestRig, start_policy: impl FnOnce() -> Proc) {
    let second = Duration::from_secs(1);
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["--set", "world.pace=wall", "service", "world"]);
    let mut supervisor = rig.spawn(&["service", "supervisor"]);
    let _encoder = rig.spawn(&["service", "encoder"]);
    let _policy = start_policy();
    for name in ["world", "supervisor", "encoder", "policy"] {
        rig.wait_live(name);
    }
    let protocol = rig.protocol("orphan", &[("trained-a", 0.0)], 90.0);
    let _eval = rig.spawn(&["eval", "--external", "--protocol", protocol.to_str().expect("utf-8 path")]);
    let published = || {
        rig.live_services()
            .into_iter()
            .find(|(n, _)| n == "policy")
            .and_then(|(_, s)| s["published"].as_u64())
            .unwrap_or(0)
    };
    let running = wait_for(60 * second, || (published() > 20).then_some(()));
    assert!(running.is_some(), "the policy never commanded the trial");
    signal(supervisor.child.id(), "KILL");
    let _ = supervisor.child.wait();
    // The grace, the liveliness lease and a loaded machine: then nothing more.
    std::thread::sleep(3 * second);
    let after_kill = published();
    std::thread::sleep(3 * second);
    assert_eq!(published(), after_kill, "the policy went on commanding a trial whose supervisor is dead");
}
