//! The gain history: every gain set the tick applied, oldest first, with the id it was
//! given, the tick it took effect at, where it came from and the controller it ran with.
//! The newest entry is the active set. Entries not yet published on `gains` wait here.
//! It keeps the newest `[service] history_len` sets and counts the ones it dropped.

use poise_ipc::{GainSet, GainSource};
use std::collections::VecDeque;

/// One entry of the gain history.
#[derive(Debug, Clone, PartialEq)]
pub struct GainRecord {
    /// The gain set's id (1 is the set the daemon started with).
    pub gain_id: u64,
    /// The tick it took effect at.
    pub applied_tick: u64,
    /// Where it came from.
    pub source: GainSource,
    /// The controller it ran with.
    pub controller: String,
    /// K.
    pub values: Vec<f64>,
}

/// The applied gain sets and the ids of the next ones.
#[derive(Debug, Clone)]
pub struct GainHistory {
    records: VecDeque<GainRecord>,
    capacity: usize,
    dropped: u64,
    next_gain_id: u64,
    unpublished: Vec<GainSet>,
}

impl GainHistory {
    /// A history holding the set the engine starts with, keeping at most `capacity`
    /// (at least 2: the active set and the one before it).
    pub fn new(initial: GainRecord, capacity: usize) -> GainHistory {
        let mut h = GainHistory {
            records: VecDeque::new(),
            capacity: capacity.max(2),
            dropped: 0,
            next_gain_id: initial.gain_id + 1,
            unpublished: Vec::new(),
        };
        h.record(initial);
        h
    }

    /// The id the next gain set gets.
    pub fn next_id(&self) -> u64 {
        self.next_gain_id
    }

    /// Use up the next id.
    pub fn take_id(&mut self) -> u64 {
        let id = self.next_gain_id;
        self.next_gain_id += 1;
        id
    }

    /// A set the tick applied: it becomes the active one.
    pub fn record(&mut self, r: GainRecord) {
        if let Ok(g) = GainSet::new(
            r.gain_id,
            r.applied_tick,
            r.source,
            &r.controller,
            &r.values,
        ) {
            self.unpublished.push(g);
        }
        self.records.push_back(r);
        while self.records.len() > self.capacity {
            self.records.pop_front();
            self.dropped += 1;
        }
    }

    /// How many of the oldest sets were dropped to keep the bound.
    #[cfg(test)]
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The active set.
    pub fn active(&self) -> &GainRecord {
        self.records
            .back()
            .expect("history starts with the initial set")
    }

    /// The set before the active one.
    pub fn previous(&self) -> Option<&GainRecord> {
        self.records.len().checked_sub(2).map(|i| &self.records[i])
    }

    /// The newest entry with id `gain_id`.
    pub fn find(&self, gain_id: u64) -> Option<&GainRecord> {
        self.records.iter().rev().find(|r| r.gain_id == gain_id)
    }

    /// Every entry, oldest first.
    #[cfg(test)]
    pub fn records(&self) -> Vec<GainRecord> {
        self.records.iter().cloned().collect()
    }

    /// The history as text, newest first, one `id tick source controller K…` line per set,
    /// whole lines only, at most `max_len` bytes (an ellipsis line marks the cut); when
    /// sets were dropped, the first line is `dropped N` (two fields: no set's line).
    pub fn listing(&self, max_len: usize) -> String {
        let mut text = String::new();
        if self.dropped > 0 {
            text.push_str(&format!("dropped {}\n", self.dropped));
        }
        for h in self.records.iter().rev() {
            let k: Vec<String> = h.values.iter().map(|v| format!("{v:.6}")).collect();
            let line = format!(
                "{} {} {:?} {} {}\n",
                h.gain_id,
                h.applied_tick,
                h.source,
                h.controller,
                k.join(" ")
            );
            if text.len() + line.len() > max_len {
                text.push_str("…\n");
                break;
            }
            text.push_str(&line);
        }
        text
    }

    /// The sets recorded since the last call, for the `gains` publisher.
    pub fn take_unpublished(&mut self) -> Vec<GainSet> {
        std::mem::take(&mut self.unpublished)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(gain_id: u64, tick: u64, source: GainSource) -> GainRecord {
        GainRecord {
            gain_id,
            applied_tick: tick,
            source,
            controller: "lqr".into(),
            values: vec![-0.25, -5.25, -0.0914, -0.462],
        }
    }

    #[test]
    fn ids_active_previous_and_listing() {
        let mut h = GainHistory::new(rec(1, 0, GainSource::Config), 1000);
        assert_eq!(h.previous(), None);
        assert_eq!((h.next_id(), h.take_id(), h.next_id()), (2, 2, 3));
        h.record(rec(2, 50, GainSource::Cli));
        h.record(rec(1, 80, GainSource::Revert));
        assert_eq!(h.active().applied_tick, 80);
        assert_eq!(h.previous().unwrap().gain_id, 2);
        assert_eq!(h.find(1).unwrap().applied_tick, 80);
        assert_eq!(h.find(7), None);
        assert_eq!(h.take_unpublished().len(), 3);
        assert!(h.take_unpublished().is_empty());
        let text = h.listing(1000);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "1 80 Revert lqr -0.250000 -5.250000 -0.091400 -0.462000",
                "2 50 Cli lqr -0.250000 -5.250000 -0.091400 -0.462000",
                "1 0 Config lqr -0.250000 -5.250000 -0.091400 -0.462000",
            ]
        );
        let cut = h.listing(lines[0].len() + 1);
        assert_eq!(cut.lines().collect::<Vec<_>>(), [lines[0], "…"]);
    }

    #[test]
    fn the_oldest_sets_are_dropped_and_counted() {
        let mut h = GainHistory::new(rec(1, 0, GainSource::Config), 3);
        for i in 2..=6 {
            h.record(rec(i, 10 * i, GainSource::Cli));
        }
        let ids: Vec<u64> = h.records().iter().map(|r| r.gain_id).collect();
        assert_eq!(ids, [4, 5, 6]);
        assert_eq!(h.dropped(), 3);
        assert_eq!(h.previous().unwrap().gain_id, 5);
        assert_eq!(h.find(2), None);
        let text = h.listing(1000);
        assert_eq!(text.lines().next(), Some("dropped 3"));
        assert_eq!(text.lines().count(), 4);
    }
}
