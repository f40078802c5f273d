//! `dtppo-peer`: a peer that is not part of the run, for the cross-host tests. It sends the
//! bridge at `--connect` raw bytes that are not zenoh, then, over zenoh, a join for another
//! run, a join for a local actor id, garbage as a join and as a share, and a well-formed
//! share of another config; it prints one line per attempt with the bridge's answer and
//! exits 0 only when every attempt was refused.

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use actor::remote::codec::{Ack, Join, Joined, encode_share};
use common::wire::{RolloutHeader, Transition, WIRE_VERSION};
use zenoh::Wait;

/// Bytes from a xorshift stream (not random, just not a message).
fn junk(n: usize) -> Vec<u8> {
    let mut x = 0x2545_f491_4f6c_dd1du64;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// The first answer to `key` with `payload`, asking again for up to 30 s while nobody answers.
fn ask(z: &zenoh::Session, key: &str, payload: Vec<u8>) -> Option<Vec<u8>> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        let replies = z.get(key).payload(payload.clone()).timeout(Duration::from_secs(2)).wait().ok()?;
        // An error reply is zenoh's own (a timeout): ask again.
        if let Ok(Ok(s)) = replies.recv().map(|r| r.into_result()) {
            return Some(s.payload().to_bytes().into_owned());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    None
}

/// Whether `answer` is a refusal; prints it.
fn refused(what: &str, answer: Option<Vec<u8>>) -> bool {
    match answer.as_deref().map(Ack::decode) {
        Some(Ok(Ack::Refused(why))) => {
            println!("{what}: refused: {why}");
            true
        }
        other => {
            println!("{what}: NOT REFUSED: {other:?}");
            false
        }
    }
}

/// A stranger to a run: every attempt must be refused by the bridge.
#[derive(clap::Parser)]
struct Args {
    /// The bridge's endpoint, `tcp/<host>:<port>`.
    #[arg(long)]
    connect: String,
    /// The run id the bridge serves.
    #[arg(long)]
    run_id: String,
    /// A remote actor id of the run.
    #[arg(long)]
    actor_id: u32,
}

fn main() -> ExitCode {
    let Args { connect: endpoint, run_id, actor_id: remote } = <Args as clap::Parser>::parse();
    // Not zenoh at all: bytes straight at the bridge's port.
    let addr = endpoint.trim_start_matches("tcp/");
    match addr.parse().map(|a| std::net::TcpStream::connect_timeout(&a, Duration::from_secs(5))) {
        Ok(Ok(mut s)) => println!("raw tcp: wrote {} bytes: {:?}", 4096, s.write_all(&junk(4096)).is_ok()),
        other => println!("raw tcp: could not connect: {other:?}"),
    }
    let z = match actor::remote::open_session(&endpoint) {
        Ok(z) => z,
        Err(e) => {
            eprintln!("cannot open a zenoh session: {e}");
            return ExitCode::from(1);
        }
    };
    let keys = actor::remote::Keys::new(&run_id);
    let join = |id: u32| Join { wire_version: WIRE_VERSION, actor_id: id }.encode();
    let mut all = refused("join of another run", ask(&z, &actor::remote::Keys::new("not-this-run").join, join(remote)));
    all &= refused("join as a local actor id", ask(&z, &keys.join, join(0)));
    all &= refused("garbage as a join", ask(&z, &keys.join, junk(300)));
    all &= refused("garbage as a share", ask(&z, &keys.rollout, junk(5000)));
    // A well-formed share of another config, in a session joined properly.
    let joined = ask(&z, &keys.join, join(remote)).and_then(|b| Joined::decode(&b).ok());
    let Some(joined) = joined else {
        println!("join as the remote actor id: no answer");
        return ExitCode::from(1);
    };
    let h = RolloutHeader {
        actor_id: remote,
        config_hash: joined.config_hash ^ 1,
        policy_version: 1,
        len: 1,
        ..RolloutHeader::default()
    };
    all &= refused(
        "share of another config",
        ask(&z, &keys.rollout, encode_share(joined.session, &h, &[Transition::default()])),
    );
    let _ = z.close().wait();
    if all { ExitCode::SUCCESS } else { ExitCode::from(1) }
}
