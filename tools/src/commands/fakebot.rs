//! `poise fakebot`: the Balboa emulated on a pseudo-terminal. It runs poise-control's
//! `SimulatedRobot` (nonlinear plant, encoders, gyro) at 100 Hz of real time behind the wire
//! protocol of `firmware/PROTOCOL.md`, behaving like the bridge firmware: a SENSOR frame
//! every 10 ms, the latest valid COMMAND held, motors off when none came for 50 ms. The
//! accelerometer, which the simulation lacks, is synthesised from the true state.
//!
//! It prints the pty's slave path (and keeps `--link` pointing at it, so a daemon can be
//! configured with a stable path), optionally logs the true state of every frame sent
//! (`--truth`, CLOCK_MONOTONIC stamped, for comparing with what the daemon publishes), and
//! holds the robot at rest (as a hand on the bench would) until the first armed command;
//! it takes fault commands on stdin, one per line:
//! `drop N`, `garbage N`, `bitflip N`, `truncate N`, `oversize N`, `badcrc N`, `replay N`
//! (apply to the next N frames), `stall MS` (send nothing), `close` (hang the pty up, like
//! a pulled cable), `reopen` (a new pty, relinked), `upright` (put the robot back at rest),
//! `quit`.

use crate::error::CliError;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::pty::{PtyMaster, grantpt, posix_openpt, ptsname_r, unlockpt};
use nix::sys::stat::Mode;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use poise_control::sim::{SimConfig, SimulatedRobot};
use poise_protocol::{
    Command, Deframer, Frame, Hello, MAX_ENCODED, Payload, Sensor, SeqCheck, SeqTracker, cmd_flags,
    encode, status_bits,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::io::{BufRead, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// `poise fakebot [--link PATH] [--truth FILE] …`
#[derive(clap::Args, Debug)]
pub struct FakebotArgs {
    /// Keep a symlink here pointing at the current pty.
    #[arg(long)]
    link: Option<PathBuf>,
    /// Append the true state of every frame sent: `mono_ns seq phi theta phi_dot theta_dot`.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Seed of the plant, sensor and fault randomness.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Initial pitch [deg].
    #[arg(long, default_value_t = 2.0)]
    theta0_deg: f64,
    /// Gyro noise σ [deg/s].
    #[arg(long, default_value_t = 0.2)]
    gyro_noise_dps: f64,
    /// Accelerometer noise σ [g].
    #[arg(long, default_value_t = 0.02)]
    accel_noise_g: f64,
    /// Probability that a frame is dropped (continuous fault).
    #[arg(long, default_value_t = 0.0)]
    drop_prob: f64,
    /// Probability that a frame gets one corrupted byte (continuous fault).
    #[arg(long, default_value_t = 0.0)]
    corrupt_prob: f64,
    /// Let the robot fall from the start: by default it is held at rest (as a hand holds it
    /// on the bench) until the first armed command, and again after `upright`.
    #[arg(long)]
    no_hold: bool,
    /// Stop after this many seconds (default: run until `quit` or a signal).
    #[arg(long)]
    duration: Option<f64>,
}

/// Raw LSB of the IMU's gyro field (PROTOCOL.md): 35 m°/s.
pub const GYRO_DPS_PER_LSB: f64 = 0.035;
/// Raw LSB of the IMU's accelerometer fields (PROTOCOL.md): 0.061 mg.
pub const ACCEL_G_PER_LSB: f64 = 0.061e-3;
const PERIOD: Duration = Duration::from_millis(10);
const COMMAND_TIMEOUT: Duration = Duration::from_millis(50);
const G: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Drop,
    Garbage,
    BitFlip,
    Truncate,
    Oversize,
    BadCrc,
    Replay,
}

enum Ctl {
    Fault(Fault, u32),
    Stall(Duration),
    Close,
    Reopen,
    Upright,
    Quit,
}

/// Why a line on the control input was ignored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum CtlError {
    #[error("`{line}`: {count:?} is not a count")]
    NotACount { line: String, count: String },
    #[error(
        "unknown command `{0}` (drop|garbage|bitflip|truncate|oversize|badcrc|replay N, stall MS, close, reopen, upright, quit)"
    )]
    Unknown(String),
}

fn parse_ctl(line: &str) -> Result<Ctl, CtlError> {
    let word = line.split_whitespace().next().unwrap_or("");
    let n = || -> Result<u32, CtlError> {
        match line.split_whitespace().nth(1) {
            None => Ok(1),
            Some(v) => v.parse().map_err(|_| CtlError::NotACount {
                line: line.to_string(),
                count: v.to_string(),
            }),
        }
    };
    let fault = |f: Fault| -> Result<Ctl, CtlError> { Ok(Ctl::Fault(f, n()?)) };
    match word {
        "drop" => fault(Fault::Drop),
        "garbage" => fault(Fault::Garbage),
        "bitflip" => fault(Fault::BitFlip),
        "truncate" => fault(Fault::Truncate),
        "oversize" => fault(Fault::Oversize),
        "badcrc" => fault(Fault::BadCrc),
        "replay" => fault(Fault::Replay),
        "stall" => Ok(Ctl::Stall(Duration::from_millis(n()? as u64))),
        "close" => Ok(Ctl::Close),
        "reopen" => Ok(Ctl::Reopen),
        "upright" => Ok(Ctl::Upright),
        "quit" => Ok(Ctl::Quit),
        other => Err(CtlError::Unknown(other.to_string())),
    }
}

/// The pty pair; the slave end is held open too, so the line stays configured (raw) while
/// no daemon has it open.
struct Pty {
    master: PtyMaster,
    _slave: OwnedFd,
}

/// A pty pair as serialport's `TTYPort::pair` made it: the slave opened without becoming
/// our controlling terminal and put in raw mode; the master non-blocking.
fn pty_pair() -> nix::Result<(PtyMaster, OwnedFd, String)> {
    let master = posix_openpt(OFlag::O_RDWR)?;
    grantpt(&master)?;
    unlockpt(&master)?;
    let path = ptsname_r(&master)?;
    let slave = nix::fcntl::open(
        path.as_str(),
        OFlag::O_RDWR | OFlag::O_NOCTTY | OFlag::O_NONBLOCK,
        Mode::empty(),
    )?;
    let mut raw = tcgetattr(&slave)?;
    cfmakeraw(&mut raw);
    tcsetattr(&slave, SetArg::TCSANOW, &raw)?;
    fcntl(&slave, FcntlArg::F_SETFL(OFlag::empty()))?;
    let fl = fcntl(&master, FcntlArg::F_GETFL)?;
    fcntl(
        &master,
        FcntlArg::F_SETFL(OFlag::from_bits_retain(fl) | OFlag::O_NONBLOCK),
    )?;
    Ok((master, slave, path))
}

fn open_pty(link: Option<&PathBuf>) -> Result<(Pty, String), CliError> {
    let (master, slave, path) =
        pty_pair().map_err(|e| CliError::io_at("cannot open a pty pair", e.into()))?;
    if let Some(l) = link {
        let tmp = l.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&path, &tmp)
            .and_then(|_| std::fs::rename(&tmp, l))
            .map_err(|e| {
                CliError::io_at(format_args!("cannot link {} to {path}", l.display()), e)
            })?;
    }
    Ok((
        Pty {
            master,
            _slave: slave,
        },
        path,
    ))
}

/// Print the pty's path; a reader that went away is no reason to stop emulating.
fn announce(path: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "pty {path}");
    let _ = out.flush();
}

fn mono_ns() -> u64 {
    poise_engine::rt::now_ns()
}

/// One non-blocking write; a full buffer drops the rest, as a USB endpoint nobody reads
/// would.
fn write_all_nonblocking(fd: impl AsFd, bytes: &[u8]) {
    let _ = nix::unistd::write(fd, bytes);
}

fn sat_i16(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// Run the fake robot until its control input closes (or `--seconds`).
///
/// # Errors
/// Bad options, or a pseudo-terminal that cannot be opened.
pub fn run(args: FakebotArgs) -> Result<(), CliError> {
    let cfg = SimConfig {
        seed: args.seed,
        theta0_deg: args.theta0_deg,
        gyro_sigma_degps: args.gyro_noise_dps,
        ..SimConfig::default()
    };
    let mut robot = SimulatedRobot::new(&cfg).map_err(|e| format!("fakebot: {e}"))?;
    let r_m = cfg.params.r_m;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ 0xFA4E);
    let accel_noise = Normal::new(0.0, args.accel_noise_g.max(0.0))
        .map_err(|e| format!("--accel-noise-g: {e}"))?;
    for (name, p) in [
        ("--drop-prob", args.drop_prob),
        ("--corrupt-prob", args.corrupt_prob),
    ] {
        if !(0.0..=1.0).contains(&p) {
            return Err(format!("{name} = {p}: must be a probability in [0, 1]").into());
        }
    }
    let mut truth = match &args.truth {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).map_err(|e| format!("{}: {e}", p.display()))?,
        )),
        None => None,
    };
    let (mut pty, path) = open_pty(args.link.as_ref())?;
    announce(&path);

    let (tx, rx) = mpsc::channel::<Ctl>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if line.trim().is_empty() {
                continue;
            }
            match parse_ctl(line.trim()) {
                Ok(c) => {
                    if tx.send(c).is_err() {
                        break;
                    }
                }
                Err(e) => eprintln!("fakebot: {e}"),
            }
        }
    });

    let t_start = Instant::now();
    let mut next = Instant::now() + PERIOD;
    let mut seq: u16 = 0;
    let mut deframer = Deframer::new();
    let mut cmd_seq = SeqTracker::default();
    let mut last_cmd: Option<(Command, u16, Instant)> = None;
    let mut cmds_ok: u16 = 0;
    let mut rx_error = false;
    let mut faults: Vec<(Fault, u32)> = Vec::new();
    let mut stall_until: Option<Instant> = None;
    let mut closed = false;
    let mut history: Vec<Vec<u8>> = Vec::new();
    let mut prev_phi_dot = 0.0;
    let mut boot_us: u32 = 0;
    let mut hello_due = true;
    let mut held = !args.no_hold;
    let x0 = robot.true_state();
    let mut buf = [0u8; 256];
    loop {
        if args
            .duration
            .is_some_and(|d| t_start.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        while let Ok(c) = rx.try_recv() {
            match c {
                Ctl::Fault(f, n) => faults.push((f, n)),
                Ctl::Stall(d) => stall_until = Some(Instant::now() + d),
                Ctl::Close => {
                    // Hanging up the pty: drop it and the link.
                    if let Some(l) = &args.link {
                        let _ = std::fs::remove_file(l);
                    }
                    closed = true;
                    let (p, _) = open_pty(None)?; // keep a placeholder pair; never linked
                    pty = p;
                    eprintln!("fakebot: closed");
                }
                Ctl::Reopen => {
                    let (p, path) = open_pty(args.link.as_ref())?;
                    pty = p;
                    closed = false;
                    deframer.clear();
                    cmd_seq.reset();
                    last_cmd = None;
                    hello_due = true;
                    announce(&path);
                }
                Ctl::Upright => {
                    robot.reset([robot.true_state()[0], x0[1], 0.0, 0.0]);
                    held = !args.no_hold;
                }
                Ctl::Quit => return Ok(()),
            }
        }
        let fd = pty.master.as_fd();
        // Commands: read what is there.
        if !closed {
            loop {
                let n = match nix::unistd::read(fd, &mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => n,
                };
                for &b in &buf[..n] {
                    match deframer.push(b) {
                        None => {}
                        Some(Err(_)) => rx_error = true,
                        Some(Ok(f)) => match f.payload {
                            Payload::Command(c) => {
                                if cmd_seq.check(f.seq) == SeqCheck::Replay {
                                    rx_error = true;
                                } else {
                                    cmds_ok = cmds_ok.wrapping_add(1);
                                    last_cmd = Some((c, f.seq, Instant::now()));
                                }
                            }
                            Payload::HelloRequest { .. } => {
                                cmd_seq.reset();
                                hello_due = true;
                            }
                            _ => rx_error = true,
                        },
                    }
                }
            }
        }
        // The watchdog: a command older than 50 ms stops the motors.
        let now = Instant::now();
        let fresh = last_cmd.filter(|(_, _, t)| now.duration_since(*t) <= COMMAND_TIMEOUT);
        let (u_v, motors_on) = match fresh {
            Some((c, _, _)) if c.flags & cmd_flags::ARM != 0 => (
                0.5 * (c.motor_mv[0] as f64 + c.motor_mv[1] as f64) / 1000.0,
                true,
            ),
            _ => (0.0, false),
        };
        if motors_on {
            held = false;
        }
        let reading = if held {
            // In the hand: at rest where it was put, the sensors still sampling.
            robot.reset([robot.true_state()[0], x0[1], 0.0, 0.0])
        } else {
            robot.step(u_v)
        };
        let x = robot.true_state();
        boot_us = boot_us.wrapping_add(10_000);
        let phi_ddot = (x[2] - prev_phi_dot) / 0.01;
        prev_phi_dot = x[2];
        let (s, c) = x[1].sin_cos();
        let ax_g = s + r_m * phi_ddot * c / G + accel_noise.sample(&mut rng);
        let az_g = c - r_m * phi_ddot * s / G + accel_noise.sample(&mut rng);
        let mut status = 0u16;
        if motors_on {
            status |= status_bits::MOTORS_ON;
        }
        if last_cmd.is_some() && fresh.is_none() {
            status |= status_bits::CMD_TIMEOUT;
        }
        if std::mem::take(&mut rx_error) {
            status |= status_bits::RX_ERROR;
        }
        let sensor = Sensor {
            board_time_us: boot_us,
            encoder: [reading.counts[0] as i32, reading.counts[1] as i32],
            gyro: [
                0,
                sat_i16(reading.gyro_radps.to_degrees() / GYRO_DPS_PER_LSB),
                0,
            ],
            accel: [
                sat_i16(ax_g / ACCEL_G_PER_LSB),
                0,
                sat_i16(az_g / ACCEL_G_PER_LSB),
            ],
            battery_mv: 7400,
            status,
            last_cmd_seq: last_cmd.map_or(0, |(_, s, _)| s),
            cmds_ok,
        };
        let stalled = stall_until.is_some_and(|t| now < t);
        if !closed && !stalled {
            let mut out = [0u8; MAX_ENCODED];
            if std::mem::take(&mut hello_due) {
                let n = encode(
                    &Frame {
                        seq,
                        payload: Payload::Hello(Hello {
                            version: poise_protocol::VERSION,
                            firmware: 0xFA4E,
                            period_us: 10_000,
                        }),
                    },
                    &mut out,
                );
                seq = seq.wrapping_add(1);
                write_all_nonblocking(fd, &out[..n]);
            }
            let n = encode(
                &Frame {
                    seq,
                    payload: Payload::Sensor(sensor),
                },
                &mut out,
            );
            let mut bytes = out[..n].to_vec();
            let fault = faults.first_mut().map(|(f, k)| {
                *k -= 1;
                *f
            });
            faults.retain(|(_, k)| *k > 0);
            let random_drop = args.drop_prob > 0.0 && rng.random_bool(args.drop_prob);
            if args.corrupt_prob > 0.0 && rng.random_bool(args.corrupt_prob) {
                let i = rng.random_range(0..n - 1);
                bytes[i] = rng.random_range(1..=255u8);
            }
            let wire: Option<Vec<u8>> = match fault {
                _ if random_drop => None,
                Some(Fault::Drop) => None,
                Some(Fault::Garbage) => {
                    let mut g: Vec<u8> = (0..rng.random_range(1..120))
                        .map(|_| rng.random())
                        .collect();
                    g.push(0);
                    g.extend_from_slice(&bytes);
                    Some(g)
                }
                Some(Fault::BitFlip) => {
                    let i = rng.random_range(0..n - 1);
                    bytes[i] ^= 1 << rng.random_range(0..8);
                    Some(bytes.clone())
                }
                Some(Fault::Truncate) => {
                    let mut t = bytes[..rng.random_range(1..n - 1)].to_vec();
                    t.push(0);
                    Some(t)
                }
                Some(Fault::Oversize) => {
                    let mut o = bytes[..n - 1].to_vec();
                    o.extend((0..rng.random_range(40..200)).map(|_| rng.random_range(1..=255u8)));
                    o.push(0);
                    Some(o)
                }
                Some(Fault::BadCrc) => {
                    let mut raw = [0u8; MAX_ENCODED];
                    // From the undamaged encoding: `bytes` may carry a random corruption.
                    let m = cobs::decode(&out[..n - 1], &mut raw)
                        .map(|r| r.frame_size())
                        .expect("our own encoding decodes");
                    raw[m - 1] ^= 0x5A;
                    let mut enc = [0u8; MAX_ENCODED + 2];
                    let k = cobs::encode(&raw[..m], &mut enc);
                    let mut v = enc[..k].to_vec();
                    v.push(0);
                    Some(v)
                }
                Some(Fault::Replay) => {
                    // An old frame again, then this one: the old one must be refused.
                    let mut v = history.first().cloned().unwrap_or_default();
                    v.extend_from_slice(&bytes);
                    Some(v)
                }
                None => Some(bytes.clone()),
            };
            history.push(out[..n].to_vec());
            if history.len() > 50 {
                history.remove(0);
            }
            if let Some(w) = wire {
                write_all_nonblocking(fd, &w);
            }
            if let Some(t) = &mut truth {
                let _ = writeln!(
                    t,
                    "{} {} {:.9} {:.9} {:.9} {:.9}",
                    mono_ns(),
                    seq,
                    x[0],
                    x[1],
                    x[2],
                    x[3]
                );
                if seq.is_multiple_of(100) {
                    let _ = t.flush();
                }
            }
            seq = seq.wrapping_add(1);
            if seq.is_multiple_of(100) {
                hello_due = true;
            }
        }
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
            next += PERIOD;
        } else {
            // Fell behind (loaded machine): skip rather than burst.
            next = now + PERIOD;
        }
    }
    if let Some(t) = &mut truth {
        t.flush().map_err(|e| format!("truth file: {e}"))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_commands_parse_and_bad_ones_are_named() {
        assert!(matches!(
            parse_ctl("drop 3"),
            Ok(Ctl::Fault(Fault::Drop, 3))
        ));
        assert!(matches!(
            parse_ctl("badcrc"),
            Ok(Ctl::Fault(Fault::BadCrc, 1))
        ));
        assert!(
            matches!(parse_ctl("stall 200"), Ok(Ctl::Stall(d)) if d == Duration::from_millis(200))
        );
        let e = parse_ctl("drop x").err().unwrap().to_string();
        assert!(e.contains("\"x\""), "{e}");
        let e = parse_ctl("explode").err().unwrap().to_string();
        assert!(e.contains("explode"), "{e}");
    }
}
