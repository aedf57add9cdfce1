//! The daemon's shared-memory topics as [`Feed`]s: the state stream alone
//! ([`subscribe_state`]), or state, gains and stats together ([`subscribe`]), each
//! retried until the daemon offers them.

use crate::Target;
use crate::error::{FeedError, SubscribeError};
use crate::feed::Feed;
use poise_ipc::{
    GainSet, GainsSubscriber, IpcNode, LoopStats, StateSample, StateSubscriber, StatsSubscriber,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How often a subscription is retried while the daemon is not there yet.
const RETRY: Duration = Duration::from_millis(50);

/// The state subscription of one daemon (gains and stats are not read).
pub struct StateFeed {
    _node: IpcNode,
    /// The subscriber.
    pub sub: StateSubscriber,
    instance: String,
}

impl Feed for StateFeed {
    fn wait(&mut self, timeout: Duration) -> Result<(), FeedError> {
        self.sub.wait(timeout)?;
        Ok(())
    }
    fn state(&mut self) -> Result<Option<StateSample>, FeedError> {
        Ok(self.sub.receive()?)
    }
    fn gains(&mut self) -> Result<Option<GainSet>, FeedError> {
        Ok(None)
    }
    fn stats(&mut self) -> Result<Option<LoopStats>, FeedError> {
        Ok(None)
    }
    fn source(&self) -> String {
        format!("poise/{}/state", self.instance)
    }
}

/// Subscribe to the state stream of `t` on a node named `name`, waiting up to
/// `timeout_s` for a daemon to publish it.
///
/// # Errors
/// No node, or no state service within `timeout_s`.
pub fn subscribe_state(
    t: &Target,
    name: &str,
    timeout_s: f64,
) -> Result<StateFeed, SubscribeError> {
    let t0 = Instant::now();
    loop {
        let node = t.node(name)?;
        match node.state_subscriber() {
            Ok(sub) => {
                return Ok(StateFeed {
                    _node: node,
                    sub,
                    instance: t.instance.clone(),
                });
            }
            Err(source) if t0.elapsed().as_secs_f64() >= timeout_s => {
                return Err(SubscribeError::Timeout {
                    instance: t.instance.clone(),
                    topics: "state",
                    timeout_s,
                    source,
                });
            }
            Err(_) => std::thread::sleep(RETRY),
        }
    }
}

/// The three subscriptions of one daemon, opened on one node: what `poise record` and the
/// bridges read.
pub struct Subs {
    _node: IpcNode,
    instance: String,
    /// The state topic (every tick).
    pub state: StateSubscriber,
    /// The gains topic (each gain set as it took effect).
    pub gains: GainsSubscriber,
    /// The stats topic (about 1 Hz).
    pub stats: StatsSubscriber,
}

impl Feed for Subs {
    fn wait(&mut self, timeout: Duration) -> Result<(), FeedError> {
        self.state.wait(timeout)?;
        Ok(())
    }
    fn state(&mut self) -> Result<Option<StateSample>, FeedError> {
        Ok(self.state.receive()?)
    }
    fn gains(&mut self) -> Result<Option<GainSet>, FeedError> {
        Ok(self.gains.receive()?)
    }
    fn stats(&mut self) -> Result<Option<LoopStats>, FeedError> {
        Ok(self.stats.receive()?)
    }
    fn source(&self) -> String {
        format!("poise/{}/state", self.instance)
    }
}

/// [`Subs`] of `t` on a node named `node_name`, opened on a fresh node per attempt (the
/// daemon creates state first, then gains and stats) every 50 ms for `timeout_s` or until
/// `stop` is set.
///
/// # Errors
/// No node, the services not there within `timeout_s`, or `stop` set first.
pub fn subscribe(
    t: &Target,
    node_name: &str,
    timeout_s: f64,
    stop: &AtomicBool,
) -> Result<Subs, SubscribeError> {
    let t0 = Instant::now();
    loop {
        let node = t.node(node_name)?;
        let opened = node.state_subscriber().and_then(|state| {
            let gains = node.gains_subscriber()?;
            let stats = node.stats_subscriber()?;
            Ok((state, gains, stats))
        });
        match opened {
            Ok((state, gains, stats)) => {
                return Ok(Subs {
                    _node: node,
                    instance: t.instance.clone(),
                    state,
                    gains,
                    stats,
                });
            }
            Err(source) if t0.elapsed().as_secs_f64() >= timeout_s => {
                return Err(SubscribeError::Timeout {
                    instance: t.instance.clone(),
                    topics: "{state,gains,stats}",
                    timeout_s,
                    source,
                });
            }
            Err(_) => std::thread::sleep(RETRY),
        }
        if stop.load(Ordering::Acquire) {
            return Err(SubscribeError::Stopped);
        }
    }
}
