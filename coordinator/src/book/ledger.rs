//! The lease book's live state, in memory: what acquire, heartbeat, fail and status read and
//! change without touching the database. Every change marks what it touched; the committer
//! takes those marks ([`Ledger::take_dirty`]) and writes them in its next transaction.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};

use h2r_storage::campaign::CampaignSpec;

/// Attempts after which a unit is parked.
pub const MAX_ATTEMPTS: u32 = 3;

/// How long completions are remembered for the seeds-per-second rate.
const RATE_WINDOW_MS: i64 = 60_000;

/// A unit that has been leased at least once and is not done.
#[derive(Clone, Debug, PartialEq)]
pub struct Unit {
    pub state: UnitState,
    pub attempts: u32,
    pub last_error: Option<String>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum UnitState {
    Pending,
    Leased { lease_id: String, deadline_ms: i64 },
    Parked,
}

impl UnitState {
    pub fn name(&self) -> &'static str {
        match self {
            UnitState::Pending => "pending",
            UnitState::Leased { .. } => "leased",
            UnitState::Parked => "parked",
        }
    }
}

/// One set bit per done unit: a million-unit campaign costs 125 KB.
#[derive(Clone, Debug, Default)]
pub struct Bits(Vec<u64>);

impl Bits {
    pub fn get(&self, i: u64) -> bool {
        self.0.get((i / 64) as usize).is_some_and(|w| w >> (i % 64) & 1 == 1)
    }

    pub fn set(&mut self, i: u64) {
        let w = (i / 64) as usize;
        if self.0.len() <= w {
            self.0.resize(w + 1, 0);
        }
        self.0[w] |= 1 << (i % 64);
    }
}

#[derive(Clone, Debug)]
pub struct Campaign {
    pub id: i64,
    pub spec: CampaignSpec,
    pub active: bool,
    /// Units below this have been leased at least once.
    pub next_unit: u64,
    pub started_ms: Option<i64>,
    pub lease_expiries: u64,
    /// Units leased before and not done, by number.
    pub units: HashMap<u64, Unit>,
    /// The pending ones among them, lowest first.
    pub queue: BTreeSet<u64>,
    pub done: Bits,
    pub done_units: u64,
    /// (time, seeds) of the completions of the last minute.
    recent: VecDeque<(i64, u64)>,
}

impl Campaign {
    pub fn new(id: i64, spec: CampaignSpec, active: bool) -> Campaign {
        Campaign {
            id,
            spec,
            active,
            next_unit: 0,
            started_ms: None,
            lease_expiries: 0,
            units: HashMap::new(),
            queue: BTreeSet::new(),
            done: Bits::default(),
            done_units: 0,
            recent: VecDeque::new(),
        }
    }

    /// Whether work remains that a worker could be given or is doing.
    fn open(&self) -> bool {
        self.active
            && (self.next_unit < self.spec.units()
                || self
                    .units
                    .values()
                    .any(|u| matches!(u.state, UnitState::Pending | UnitState::Leased { .. })))
    }

    /// Whether every unit is done.
    pub fn finished(&self) -> bool {
        self.done_units >= self.spec.units()
    }

    /// The state a unit is in, by its number.
    pub fn state_of(&self, unit: u64) -> &'static str {
        if self.done.get(unit) { "done" } else { self.units.get(&unit).map_or("pending", |u| u.state.name()) }
    }
}

/// A lease handed out.
#[derive(Clone, Debug, PartialEq)]
pub struct Issued {
    pub lease_id: String,
    pub campaign: i64,
    pub unit: u64,
    pub deadline_ms: i64,
    pub attempt: u32,
}

/// A lease row to write.
#[derive(Clone, Debug, PartialEq)]
pub struct LeaseRow {
    pub id: String,
    pub campaign: i64,
    pub unit: u64,
    pub worker: String,
    pub issued_ms: i64,
}

/// What changed since the last commit: written by the committer in one transaction.
#[derive(Debug, Default)]
pub struct Dirty {
    pub leases: Vec<LeaseRow>,
    /// (campaign, unit, its state now); units done since are left out (the commit that made
    /// them done wrote them).
    pub units: Vec<(i64, u64, Unit)>,
    /// (campaign, next_unit, started_ms, lease_expiries).
    pub campaigns: Vec<(i64, u64, Option<i64>, u64)>,
}

impl Dirty {
    pub fn is_empty(&self) -> bool {
        self.leases.is_empty() && self.units.is_empty() && self.campaigns.is_empty()
    }
}

#[derive(Debug, Default)]
pub struct Ledger {
    /// By id: leases are handed out in campaign order.
    pub campaigns: BTreeMap<i64, Campaign>,
    /// Live leases, to their unit.
    pub leases: HashMap<String, (i64, u64)>,
    dirty_units: BTreeSet<(i64, u64)>,
    dirty_campaigns: BTreeSet<i64>,
    new_leases: Vec<LeaseRow>,
    last_expiry_ms: i64,
    /// When this book was loaded: the rate window starts no earlier.
    pub opened_ms: i64,
    /// Registered worker ids: a lease goes only to one of them.
    pub workers: std::collections::HashSet<String>,
    /// The last time the coordinator could not store a shard, and why; cleared by the next
    /// shard it stores.
    pub storage_error: Option<(i64, String)>,
}

/// Why a lease could not be failed.
#[derive(Debug, PartialEq)]
pub struct NotLive;

impl Ledger {
    pub fn new(opened_ms: i64) -> Ledger {
        Ledger { opened_ms, ..Default::default() }
    }

    pub fn campaign_by_name(&self, name: &str) -> Option<&Campaign> {
        self.campaigns.values().find(|c| c.spec.name == name)
    }

    pub fn campaign_by_name_mut(&mut self, name: &str) -> Option<&mut Campaign> {
        self.campaigns.values_mut().find(|c| c.spec.name == name)
    }

    /// Expired leases back to the queue (or parked after their last attempt), counted.
    pub fn expire(&mut self, now: i64) {
        for c in self.campaigns.values_mut() {
            let mut expired = 0;
            for (&n, u) in c.units.iter_mut() {
                let UnitState::Leased { lease_id, deadline_ms } = &u.state else { continue };
                if *deadline_ms >= now {
                    continue;
                }
                self.leases.remove(lease_id);
                expired += 1;
                if u.attempts >= MAX_ATTEMPTS {
                    u.state = UnitState::Parked;
                    u.last_error = Some(format!("lease expired {} times", u.attempts));
                } else {
                    u.state = UnitState::Pending;
                    c.queue.insert(n);
                }
                self.dirty_units.insert((c.id, n));
            }
            if expired > 0 {
                c.lease_expiries += expired;
                self.dirty_campaigns.insert(c.id);
            }
        }
        self.last_expiry_ms = now;
    }

    /// Up to `max` leases for `worker`: returned units first, then fresh ones, campaign by
    /// campaign; the flag says whether every campaign is finished (nothing left to give or
    /// being done).
    pub fn acquire(
        &mut self,
        worker: &str,
        max: u32,
        now: i64,
        lease_ms: i64,
        mut new_id: impl FnMut() -> String,
    ) -> (Vec<Issued>, bool) {
        // Expiry scans the live units: often enough at a tenth of a second.
        if now - self.last_expiry_ms >= 100 {
            self.expire(now);
        }
        let mut picked = Vec::new();
        for c in self.campaigns.values_mut().filter(|c| c.active) {
            while picked.len() < max as usize {
                let Some(n) = c.queue.pop_first() else { break };
                picked.push((c.id, n));
            }
        }
        for c in self.campaigns.values_mut().filter(|c| c.active) {
            while picked.len() < max as usize && c.next_unit < c.spec.units() {
                picked.push((c.id, c.next_unit));
                c.next_unit += 1;
                c.started_ms.get_or_insert(now);
                self.dirty_campaigns.insert(c.id);
            }
        }
        let deadline_ms = now + lease_ms;
        let mut issued = Vec::with_capacity(picked.len());
        for (cid, n) in picked {
            let c = self.campaigns.get_mut(&cid).expect("picked from it");
            let lease_id = new_id();
            let u =
                c.units.entry(n).or_insert(Unit { state: UnitState::Pending, attempts: 0, last_error: None });
            u.attempts += 1;
            u.state = UnitState::Leased { lease_id: lease_id.clone(), deadline_ms };
            self.leases.insert(lease_id.clone(), (cid, n));
            self.dirty_units.insert((cid, n));
            self.new_leases.push(LeaseRow {
                id: lease_id.clone(),
                campaign: cid,
                unit: n,
                worker: worker.to_string(),
                issued_ms: now,
            });
            issued.push(Issued { lease_id, campaign: cid, unit: n, deadline_ms, attempt: u.attempts });
        }
        let drained = issued.is_empty() && !self.campaigns.values().any(Campaign::open);
        (issued, drained)
    }

    /// The campaign, unit number and unit of a lease that is live now.
    fn live(&mut self, lease_id: &str) -> Option<(i64, u64, &mut Unit)> {
        let &(cid, n) = self.leases.get(lease_id)?;
        let u = self.campaigns.get_mut(&cid)?.units.get_mut(&n)?;
        matches!(&u.state, UnitState::Leased { lease_id: l, .. } if l == lease_id).then_some((cid, n, u))
    }

    /// Extends a live lease to `now + lease_ms`; `None` when it was lost (expired, re-queued
    /// or done). Not written: after a restart every live lease gets a full term anyway.
    pub fn heartbeat(&mut self, lease_id: &str, now: i64, lease_ms: i64) -> Option<i64> {
        let (_, _, u) = self.live(lease_id)?;
        let deadline = now + lease_ms;
        if let UnitState::Leased { deadline_ms, .. } = &mut u.state {
            *deadline_ms = deadline;
        }
        Some(deadline)
    }

    /// A worker gave up on its unit: back to the queue, or parked after its last attempt;
    /// says whether it was parked.
    pub fn fail(&mut self, lease_id: &str, error: &str) -> Result<bool, NotLive> {
        let (cid, n, u) = self.live(lease_id).ok_or(NotLive)?;
        u.last_error = Some(error.to_string());
        let parked = u.attempts >= MAX_ATTEMPTS;
        if parked {
            u.state = UnitState::Parked;
        } else {
            u.state = UnitState::Pending;
            self.campaigns.get_mut(&cid).expect("live").queue.insert(n);
        }
        self.leases.remove(lease_id);
        self.dirty_units.insert((cid, n));
        Ok(parked)
    }

    /// A campaign's parked units back to the queue with their attempts reset; how many.
    pub fn retry(&mut self, cid: i64) -> u64 {
        let Some(c) = self.campaigns.get_mut(&cid) else { return 0 };
        let mut n = 0;
        for (&unit, u) in c.units.iter_mut().filter(|(_, u)| u.state == UnitState::Parked) {
            u.state = UnitState::Pending;
            u.attempts = 0;
            u.last_error = None;
            c.queue.insert(unit);
            self.dirty_units.insert((cid, unit));
            n += 1;
        }
        n
    }

    /// Stops handing out a campaign's units for a deletion; refused (false) while one is leased.
    pub fn hold_for_deletion(&mut self, cid: i64) -> bool {
        let Some(c) = self.campaigns.get_mut(&cid) else { return false };
        if c.units.values().any(|u| matches!(u.state, UnitState::Leased { .. })) {
            return false;
        }
        c.active = false;
        true
    }

    /// Forgets a deleted campaign, and whatever of it was still to be written.
    pub fn remove_campaign(&mut self, cid: i64) {
        self.campaigns.remove(&cid);
        self.leases.retain(|_, (c, _)| *c != cid);
        self.dirty_units.retain(|(c, _)| *c != cid);
        self.dirty_campaigns.remove(&cid);
        self.new_leases.retain(|l| l.campaign != cid);
    }

    pub fn is_done(&self, cid: i64, unit: u64) -> bool {
        self.campaigns.get(&cid).is_some_and(|c| c.done.get(unit))
    }

    /// A committed completion: the unit is done, whatever state it was in.
    pub fn mark_done(&mut self, cid: i64, unit: u64, now: i64) {
        let Some(c) = self.campaigns.get_mut(&cid) else { return };
        if c.done.get(unit) {
            return;
        }
        c.done.set(unit);
        c.done_units += 1;
        c.queue.remove(&unit);
        if let Some(Unit { state: UnitState::Leased { lease_id, .. }, .. }) = c.units.remove(&unit) {
            self.leases.remove(&lease_id);
        }
        c.recent.push_back((now, c.spec.unit_seeds(unit).count() as u64));
        while c.recent.front().is_some_and(|&(t, _)| t < now - RATE_WINDOW_MS) {
            c.recent.pop_front();
        }
    }

    /// Everything changed since the last call, for the committer to write.
    pub fn take_dirty(&mut self) -> Dirty {
        let mut d = Dirty { leases: std::mem::take(&mut self.new_leases), ..Default::default() };
        for (cid, n) in std::mem::take(&mut self.dirty_units) {
            if let Some(u) = self.campaigns.get(&cid).and_then(|c| c.units.get(&n)) {
                d.units.push((cid, n, u.clone()));
            }
        }
        for cid in std::mem::take(&mut self.dirty_campaigns) {
            if let Some(c) = self.campaigns.get(&cid) {
                d.campaigns.push((cid, c.next_unit, c.started_ms, c.lease_expiries));
            }
        }
        d
    }

    /// A batch that could not be committed: its changes are written with the next one.
    pub fn restore_dirty(&mut self, d: Dirty) {
        let mut leases = d.leases;
        leases.append(&mut self.new_leases);
        self.new_leases = leases;
        self.dirty_units.extend(d.units.into_iter().map(|(c, n, _)| (c, n)));
        self.dirty_campaigns.extend(d.campaigns.into_iter().map(|(c, ..)| c));
    }

    /// Seeds completed per second over the last minute (or since the campaign or this book
    /// started, when later).
    pub fn seeds_per_second(&self, c: &Campaign, now: i64) -> f64 {
        let start = (now - RATE_WINDOW_MS).max(c.started_ms.unwrap_or(now)).max(self.opened_ms);
        let seeds: u64 = c.recent.iter().filter(|&&(t, _)| t >= start).map(|&(_, s)| s).sum();
        seeds as f64 / ((now - start) as f64 / 1e3).max(1e-3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(seeds: u64, unit: u64) -> CampaignSpec {
        CampaignSpec {
            name: "c".into(),
            preset: "t0".into(),
            planner: "idle".into(),
            planner_params: "{}".into(),
            seed_start: 0,
            seed_end: seeds,
            unit_size: unit,
            observations: Default::default(),
        }
    }

    fn ledger(units: u64) -> Ledger {
        let mut l = Ledger::new(0);
        l.campaigns.insert(1, Campaign::new(1, spec(units, 1), true));
        l
    }

    fn ids() -> impl FnMut() -> String {
        let mut i = 0;
        move || {
            i += 1;
            format!("{i:032x}")
        }
    }

    #[test]
    fn units_are_handed_out_in_order_once_each_until_drained() {
        let mut l = ledger(5);
        let mut id = ids();
        let (a, drained) = l.acquire("w", 3, 0, 1000, &mut id);
        assert_eq!(a.iter().map(|i| i.unit).collect::<Vec<_>>(), [0, 1, 2]);
        assert!(!drained);
        let (b, _) = l.acquire("w", 3, 0, 1000, &mut id);
        assert_eq!(b.iter().map(|i| i.unit).collect::<Vec<_>>(), [3, 4]);
        let (none, drained) = l.acquire("w", 3, 0, 1000, &mut id);
        assert!(none.is_empty());
        assert!(!drained, "five units are still being done");
        for i in a.iter().chain(&b) {
            l.mark_done(1, i.unit, 10);
        }
        assert!(l.acquire("w", 3, 20, 1000, &mut id).1, "all done: drained");
        assert_eq!(l.campaigns[&1].done_units, 5);
    }

    #[test]
    fn an_expired_lease_returns_first_and_parks_after_three_attempts() {
        let mut l = ledger(4);
        let mut id = ids();
        let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
        assert_eq!(a[0].unit, 0);
        // A heartbeat keeps it past its first deadline.
        assert_eq!(l.heartbeat(&a[0].lease_id, 900, 1000), Some(1900));
        let (b, _) = l.acquire("w", 1, 1500, 1000, &mut id);
        assert_eq!(b[0].unit, 1, "unit 0 is still live");
        // Unit 0 expires at 1901: the next acquire hands it out again, as attempt 2.
        let (c, _) = l.acquire("w", 1, 2000, 1000, &mut id);
        assert_eq!((c[0].unit, c[0].attempt), (0, 2));
        assert_eq!(l.heartbeat(&a[0].lease_id, 2000, 1000), None, "the first lease is lost");
        assert_eq!(l.campaigns[&1].lease_expiries, 1, "unit 1's lease expired at 2500, not yet seen");
        let (d, _) = l.acquire("w", 1, 3100, 1000, &mut id);
        assert_eq!((d[0].unit, d[0].attempt), (0, 3));
        // Its third lease expires too: parked, with the reason.
        l.expire(4200);
        let u = &l.campaigns[&1].units[&0];
        assert_eq!(u.state, UnitState::Parked);
        assert_eq!(u.last_error.as_deref(), Some("lease expired 3 times"));
        assert_eq!(l.campaigns[&1].state_of(0), "parked");
    }

    #[test]
    fn a_failed_unit_is_retried_then_parked_and_a_dead_lease_cannot_fail() {
        let mut l = ledger(1);
        let mut id = ids();
        for attempt in 1..=3 {
            let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
            assert_eq!((a[0].unit, a[0].attempt), (0, attempt));
            assert_eq!(l.fail(&a[0].lease_id, "boom"), Ok(attempt == 3));
            assert_eq!(l.fail(&a[0].lease_id, "again"), Err(NotLive));
        }
        assert!(l.acquire("w", 1, 0, 1000, &mut id).0.is_empty());
        assert!(l.acquire("w", 1, 0, 1000, &mut id).1, "a parked unit leaves nothing to do");
        assert_eq!(l.campaigns[&1].units[&0].last_error.as_deref(), Some("boom"));
    }

    #[test]
    fn a_late_completion_makes_the_unit_done_and_fences_its_new_lease() {
        let mut l = ledger(1);
        let mut id = ids();
        let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
        let (b, _) = l.acquire("w", 1, 1500, 1000, &mut id);
        assert_eq!(b[0].unit, 0, "re-leased after expiry");
        l.mark_done(1, a[0].unit, 1600);
        assert!(l.is_done(1, 0));
        assert_eq!(l.heartbeat(&b[0].lease_id, 1700, 1000), None);
        assert_eq!(l.fail(&b[0].lease_id, "x"), Err(NotLive));
    }

    #[test]
    fn dirty_state_is_taken_once_and_restored_when_a_commit_fails() {
        let mut l = ledger(3);
        let mut id = ids();
        let (a, _) = l.acquire("w", 2, 5, 1000, &mut id);
        let d = l.take_dirty();
        assert_eq!(d.leases.len(), 2);
        assert_eq!(d.units.len(), 2);
        assert_eq!(d.campaigns, vec![(1, 2, Some(5), 0)]);
        assert!(l.take_dirty().is_empty());
        l.restore_dirty(d);
        let d = l.take_dirty();
        assert_eq!((d.leases.len(), d.units.len(), d.campaigns.len()), (2, 2, 1));
        // A unit done before its change is written is left to the commit that made it done.
        l.fail(&a[0].lease_id, "x").unwrap();
        l.mark_done(1, 0, 10);
        assert!(l.take_dirty().units.is_empty());
    }

    #[test]
    fn the_rate_counts_the_last_minute_of_seeds() {
        let mut l = Ledger::new(0);
        l.campaigns.insert(1, Campaign::new(1, spec(100, 10), true));
        let mut id = ids();
        l.acquire("w", 10, 0, 1_000_000, &mut id);
        l.mark_done(1, 0, 1_000);
        l.mark_done(1, 9, 59_000);
        let c = &l.campaigns[&1];
        assert!((l.seeds_per_second(c, 60_000) - 20.0 / 60.0).abs() < 1e-9);
        l.mark_done(1, 1, 90_000);
        let c = &l.campaigns[&1];
        assert!((l.seeds_per_second(c, 90_000) - 20.0 / 60.0).abs() < 1e-9, "the first fell out");
    }

    #[test]
    fn retry_requeues_parked_units_with_fresh_attempts() {
        let mut l = ledger(2);
        let mut id = ids();
        for _ in 0..3 {
            let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
            l.fail(&a[0].lease_id, "No space left on device").unwrap();
        }
        assert_eq!(l.campaigns[&1].state_of(0), "parked");
        l.take_dirty();
        assert_eq!(l.retry(1), 1);
        assert_eq!(l.retry(1), 0, "nothing parked any more");
        assert_eq!(l.take_dirty().units.len(), 1, "the change is written");
        let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
        assert_eq!((a[0].unit, a[0].attempt), (0, 1));
    }

    #[test]
    fn a_campaign_with_a_live_lease_is_not_deleted_and_a_deleted_one_leaves_nothing_to_write() {
        let mut l = ledger(3);
        let mut id = ids();
        let (a, _) = l.acquire("w", 1, 0, 1000, &mut id);
        assert!(!l.hold_for_deletion(1));
        l.fail(&a[0].lease_id, "x").unwrap();
        assert!(l.hold_for_deletion(1));
        assert!(l.acquire("w", 1, 0, 1000, &mut id).0.is_empty(), "held: nothing handed out");
        l.remove_campaign(1);
        assert!(l.take_dirty().is_empty());
        assert!(l.campaigns.is_empty() && l.leases.is_empty());
    }

    #[test]
    fn bits_hold_what_was_set() {
        let mut b = Bits::default();
        for i in [0, 63, 64, 1_000_000] {
            assert!(!b.get(i));
            b.set(i);
            assert!(b.get(i));
        }
        assert!(!b.get(65) && !b.get(999_999));
    }
}
