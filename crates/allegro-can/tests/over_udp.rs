//! The driver and the emulated hand over a real cannelloni UDP tunnel on localhost.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use blindswitch_allegro::{counts_to_rad, rad_to_counts};
use blindswitch_allegro_can::{AllegroHand, Emulator, HandError, StartConfig};
use blindswitch_can::Cannelloni;

/// Runs an emulated hand on its own thread: every millisecond it takes what came, and streams.
fn emulated_hand(
    positions: [f64; 16],
) -> (std::net::SocketAddr, Arc<AtomicBool>, std::thread::JoinHandle<Emulator>) {
    let mut bus = Cannelloni::listen("127.0.0.1:0".parse().unwrap()).unwrap();
    let at = bus.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let thread = std::thread::spawn(move || {
        let mut hand = Emulator::new(0);
        let mut now_ns = 0u64;
        while !stop2.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(1));
            now_ns += 1_000_000;
            hand.serve(&mut bus, now_ns, &positions).unwrap();
        }
        hand
    });
    (at, stop, thread)
}

#[test]
fn the_driver_starts_the_emulated_hand_reads_its_joints_and_drives_its_motors() {
    let positions: [f64; 16] = std::array::from_fn(|j| 0.05 * j as f64 - 0.2);
    let (at, stop, thread) = emulated_hand(positions);
    let bus = Cannelloni::connect(at, None).unwrap();
    let mut hand = AllegroHand::start(Box::new(bus), StartConfig::default()).unwrap();
    assert_eq!(hand.serial(), Some("SIM00000"));
    assert_eq!(hand.info().unwrap().firmware_version, 0x0400);
    let read = hand.next_positions(Duration::from_secs(2)).unwrap().expect("positions stream after start");
    for j in 0..16 {
        // Exactly what the counts say, and within half a count of the truth.
        assert_eq!(read[j], counts_to_rad(rad_to_counts(positions[j])));
        assert!((read[j] - positions[j]).abs() <= blindswitch_allegro::RAD_PER_COUNT / 2.0 + 1e-12);
    }
    hand.send_torques(&[0.1; 16]).unwrap();
    // Let the emulator take them, then stop.
    for _ in 0..5 {
        hand.next_positions(Duration::from_secs(1)).unwrap();
    }
    hand.stop().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    stop.store(true, Ordering::Relaxed);
    let emulator = thread.join().unwrap();
    assert!(emulator.servo_on());
    assert_eq!(emulator.periods().position_ms, 0, "stop turns the stream off");
    assert!(emulator.torque_frames() >= 8);
    assert_eq!(emulator.refused(), 0);
    // The last torques were the zeros of stop.
    assert_eq!(emulator.torques(), [0.0; 16]);
    assert!(hand.cycles() >= 6);
}

#[test]
fn a_hand_that_does_not_answer_is_a_clear_error() {
    // A port with a socket that never answers.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let bus = Cannelloni::connect(silent.local_addr().unwrap(), None).unwrap();
    let config = StartConfig { reply_timeout: Duration::from_millis(100), ..StartConfig::default() };
    let e = AllegroHand::start(Box::new(bus), config).unwrap_err();
    assert!(matches!(e, HandError::NoReply { what: "hand info", .. }), "{e}");
    assert!(e.to_string().contains("no hand info from the hand (device 0) within 100 ms"), "{e}");
}
