//! The phases: each provokes duties of the contract on a session and judges
//! them (see the crate documentation for their order and what a failure costs
//! the later ones).

use crate::report::{make, not_run, with, Check};
use crate::rules::{
    rule_bad, rule_fields, rule_latch, rule_latch_holds, rule_latency, rule_reset, rule_residue, rule_sequence, rule_shutdown_command,
    rule_sigterm, rule_stale, rule_torque, rule_watchdog, stale_wait_ns, torque_ticks, EARLY_TOLERANCE_NS, SHUTDOWN_LIMIT_MS,
    SIGTERM_WARMUP_TICKS, TORQUE_EPS_RAD_S, TORQUE_PROBE_NM,
};
use crate::session::{end, start, tail, usable, Got, Session};
use crate::{check, Abort, Ctx};
use rtarm_ipc::clock;
use rtarm_protocol::{command_flags, command_mode, state_status, JointState};
use std::time::Duration;

/// A phase after the first start: its label (the driver's log name on a
/// restart), its body, and the checks it reports with their rules.
type PhaseRow = (&'static str, fn(&mut Ctx, &mut Session) -> Result<Vec<Check>, Abort>, Vec<(&'static str, String)>);

pub(crate) fn phases(c: &mut Ctx, out: &mut Vec<Check>) -> Result<(), Abort> {
    let a = start(c, "driver-a")?;
    out.push(a.services);
    out.push(a.startup);
    let never_started = a.session.is_none();
    let mut session = a.session;
    // state-fields goes here once every state has been seen.
    let fields_at = out.len();
    match session.as_mut().filter(|s| s.broken.is_none()) {
        Some(s) => {
            let (seq, lat) = phase_sequence(c, s)?;
            out.push(seq);
            out.push(lat);
        }
        None => {
            let why = if never_started { "the driver never published state 0" } else { "state 0 was not valid" };
            out.push(not_run(check::SEQUENCE, rule_sequence(c), why));
            out.push(not_run(check::REPLY_LATENCY, rule_latency(c), why));
        }
    }
    // Each later phase on the same driver while it is in lockstep, else on a
    // fresh start (a driver that never started is not started again).
    let phases: [PhaseRow; 4] = [
        ("driver-torque", |c, s| Ok(vec![phase_torque(c, s)?]), vec![(check::TORQUE_APPLIED, rule_torque(torque_ticks(c)))]),
        ("driver-stale", |c, s| Ok(vec![phase_stale(c, s)?]), vec![(check::STALE_COMMAND, rule_stale(c))]),
        ("driver-bad", |c, s| Ok(vec![phase_bad(c, s)?]), vec![(check::BAD_COMMAND, rule_bad(c))]),
        (
            "driver-watchdog",
            phase_watchdog,
            vec![
                (check::WATCHDOG_SAFE_TORQUE, rule_watchdog(c)),
                (check::WATCHDOG_LATCH, rule_latch(c)),
                (check::LATCH_HOLDS, rule_latch_holds(c)),
                (check::RESET_CLEARS, rule_reset(c)),
            ],
        ),
    ];
    for (label, phase, names) in phases {
        let s = if never_started { Err("the driver never started".to_string()) } else { usable(c, session.take(), label)? };
        match s {
            Ok(mut s) => {
                out.extend(phase(c, &mut s)?);
                session = Some(s);
            }
            Err(why) => out.extend(names.into_iter().map(|(n, r)| not_run(n, r, &why))),
        }
    }
    if never_started {
        let why = "the driver never started";
        out.push(not_run(check::SHUTDOWN_COMMAND, rule_shutdown_command(), why));
        out.push(not_run(check::SHUTDOWN_SIGTERM, rule_sigterm(), why));
    } else {
        match usable(c, session.take(), "driver-shutdown")? {
            Ok(s) => out.push(phase_shutdown_command(c, s)?),
            Err(why) => out.push(not_run(check::SHUTDOWN_COMMAND, rule_shutdown_command(), &why)),
        }
        out.push(phase_sigterm(c)?);
    }
    if let Some(s) = session.take() {
        end(c, s, None)?;
    }
    // The per-state audit covers every state of every start.
    let fields = fields_check(c);
    out.insert(fields_at, fields);
    out.push(phase_residue(c)?);
    Ok(())
}

/// The `state-fields` check: the per-state audit over every start.
fn fields_check(c: &Ctx) -> Check {
    if c.audit.states == 0 {
        not_run(check::STATE_FIELDS, rule_fields(c), "no state was received")
    } else if c.audit.bad == 0 {
        with(
            make(check::STATE_FIELDS, true, rule_fields(c), format!("{} states from {} starts, all valid", c.audit.states, c.starts)),
            &[("states", c.audit.states as f64)],
        )
    } else {
        make(
            check::STATE_FIELDS,
            false,
            rule_fields(c),
            format!("{} of {} states invalid; first: {}", c.audit.bad, c.audit.states, c.audit.first.join("; ")),
        )
    }
}

/// Gentle torque of tick k: a slow sinusoid per joint with a little damping, |tau| <= 0.2 N m.
fn gentle(k: u64, period_s: f64, s: &JointState) -> [f64; 3] {
    let t = k as f64 * period_s;
    let mut tau = [0.0; 3];
    for (j, v) in tau.iter_mut().enumerate() {
        let phase = std::f64::consts::TAU * (0.5 * t + j as f64 / 3.0);
        *v = (0.05 * phase.sin() - 0.2 * s.theta_dot[j]).clamp(-0.2, 0.2);
    }
    tau
}

/// Problems found over many ticks: how many, and the first three.
struct Problems {
    count: u64,
    first: Vec<String>,
}

impl Problems {
    fn note(&mut self, p: String) {
        self.count += 1;
        if self.first.len() < 3 {
            self.first.push(p);
        }
    }
}

fn phase_sequence(c: &mut Ctx, s: &mut Session) -> Result<(Check, Check), Abort> {
    let mut lat: Vec<u64> = Vec::with_capacity(c.ticks as usize);
    let mut problems = Problems { count: 0, first: Vec::new() };
    let session_id = s.cur.session;
    let mut last_stamp = s.cur.header.stamp_ns;
    let mut done = 0u64;
    for k in 0..c.ticks {
        // Lockstep: nothing arrives before the command is out (checked at its time slot).
        let due = s.grid_t0 + (s.grid_k + 1) * c.period_ns;
        if due > clock::now_ns() {
            clock::sleep_until_ns(due);
        }
        while let Some(m) = s.states.try_recv()? {
            c.audit.look(&m);
            problems.note(format!("state {} arrived before the command for state {} was sent", m.header.seq, s.cur.header.seq));
            s.cur = m;
            s.cur_at = clock::now_ns();
        }
        let expect = s.cur.header.seq + 1;
        let tau = gentle(k, c.period_s, &s.cur);
        let sent = s.send_paced(c.period_ns, command_mode::CONTROL, tau)?;
        match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) => {
                lat.push(at - sent);
                done += 1;
                if m.header.seq != expect {
                    problems.note(format!("state {} after the command for state {} (expected {expect})", m.header.seq, expect - 1));
                }
                if m.session != session_id {
                    problems.note(format!("state {} has session {:#010x} (was {session_id:#010x})", m.header.seq, m.session));
                }
                if m.header.stamp_ns <= last_stamp {
                    problems.note(format!("state {} stamp_ns {} not after {last_stamp}", m.header.seq, m.header.stamp_ns));
                }
                last_stamp = m.header.stamp_ns;
                if m.status != 0 {
                    problems.note(format!("state {} has status {:#x} although its command was in time", m.header.seq, m.status));
                }
            }
            Got::Timeout => {
                problems.note(format!("no state within {} ms of the command for state {}", Ctx::ms(c.deadline_ns + c.slack_ns), expect - 1));
                s.broken = Some(format!("no reply at tick {k}"));
                break;
            }
            Got::Exited(st) => {
                problems.note(format!("the driver exited ({st}) at tick {k}; {}", tail(&s.driver)));
                s.broken = Some(format!("the driver exited at tick {k}"));
                break;
            }
        }
    }
    let seq = if problems.count == 0 {
        with(
            make(
                check::SEQUENCE,
                true,
                rule_sequence(c),
                format!(
                    "{} ticks: states 1..={} each after its command, session {session_id:#010x} constant, stamps increasing",
                    c.ticks, s.cur.header.seq
                ),
            ),
            &[("ticks", done as f64)],
        )
    } else {
        let count = problems.count;
        with(
            make(check::SEQUENCE, false, rule_sequence(c), format!("{count} problems in {done} of {} ticks; first: {}", c.ticks, problems.first.join("; "))),
            &[("ticks", done as f64), ("problems", count as f64)],
        )
    };
    Ok((seq, latency_check(c, lat)))
}

/// The `reply-latency` check over the sequence phase's latencies, ns.
fn latency_check(c: &Ctx, mut lat: Vec<u64>) -> Check {
    if lat.is_empty() {
        return not_run(check::REPLY_LATENCY, rule_latency(c), "no reply was received");
    }
    lat.sort_unstable();
    let p = |q: f64| {
        let n = lat.len();
        lat[((q * n as f64).ceil() as usize).clamp(1, n) - 1]
    };
    let (p50, p99, max) = (p(0.5), p(0.99), *lat.last().unwrap_or(&0));
    let pass = lat.len() as u64 == c.ticks && p99 <= c.period_ns && max < c.deadline_ns;
    let us = |ns: u64| ns as f64 / 1e3;
    with(
        make(
            check::REPLY_LATENCY,
            pass,
            rule_latency(c),
            format!(
                "p50 {:.0} us, p99 {:.0} us, max {:.0} us over {} replies (bounds: p99 <= {:.0} us, max < {} ms){}",
                us(p50),
                us(p99),
                us(max),
                lat.len(),
                us(c.period_ns),
                c.deadline_ms(),
                if lat.len() as u64 == c.ticks { String::new() } else { format!("; only {} of {} ticks answered", lat.len(), c.ticks) }
            ),
        ),
        &[("p50_us", us(p50)), ("p99_us", us(p99)), ("max_us", us(max)), ("samples", lat.len() as f64)],
    )
}

fn phase_torque(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let k = torque_ticks(c);
    let rule = rule_torque(k);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::TORQUE_APPLIED, rule, why));
    }
    // Runs `k` ticks of `tau`; returns the change of theta_dot.
    let mut segment = |s: &mut Session, tau: [f64; 3]| -> Result<Option<[f64; 3]>, Abort> {
        let before = s.cur.theta_dot;
        for _ in 0..k {
            if s.tick(c, tau)?.is_none() {
                return Ok(None);
            }
        }
        let after = s.cur.theta_dot;
        Ok(Some([after[0] - before[0], after[1] - before[1], after[2] - before[2]]))
    };
    let mut lines = Vec::new();
    let mut pass = true;
    let mut values = Vec::new();
    for j in 0..3 {
        let mut plus = [0.0; 3];
        plus[j] = TORQUE_PROBE_NM;
        let minus = plus.map(|v| -v);
        let Some(d0) = segment(s, [0.0; 3])? else { break };
        let Some(dp) = segment(s, plus)? else { break };
        let Some(dm) = segment(s, minus)? else { break };
        if segment(s, [0.0; 3])?.is_none() {
            break;
        }
        let ok = dp[j] > d0[j] + TORQUE_EPS_RAD_S && dm[j] < d0[j] - TORQUE_EPS_RAD_S;
        pass &= ok;
        lines.push(format!("joint {j}: d+ {:+.4}, d- {:+.4} vs d0 {:+.4} rad/s{}", dp[j], dm[j], d0[j], if ok { "" } else { " (wrong)" }));
        values.push((j, dp[j], dm[j], d0[j]));
    }
    if let Some(why) = &s.broken {
        return Ok(make(check::TORQUE_APPLIED, false, rule, format!("lockstep broke during the probe: {why}; {}", lines.join("; "))));
    }
    let mut check = make(check::TORQUE_APPLIED, pass, rule, format!("{} (±{TORQUE_PROBE_NM} N m for {k} ticks)", lines.join("; ")));
    for (j, dp, dm, d0) in values {
        check.values.insert(format!("joint{j}_d_plus_rad_s"), dp);
        check.values.insert(format!("joint{j}_d_minus_rad_s"), dm);
        check.values.insert(format!("joint{j}_d_zero_rad_s"), d0);
    }
    Ok(check)
}

fn phase_stale(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let rule = rule_stale(c);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::STALE_COMMAND, rule, why));
    }
    // A fresh, paced state first, so the stale commands come early in its period.
    if s.tick(c, [0.0; 3])?.is_none() {
        return Ok(not_run(check::STALE_COMMAND, rule, s.broken.as_deref().unwrap_or("")));
    }
    let k = s.cur.header.seq;
    let mut olds = vec![k - 1];
    if k >= 2 {
        olds.push(0);
    }
    let mut sent = 0;
    for &old in &olds {
        sent = s.send(old, command_mode::CONTROL, 0, [0.5; 3])?;
    }
    let wait = stale_wait_ns(c);
    match s.recv_until(&mut c.audit, sent + wait)? {
        Got::State(m, at) => {
            s.broken = Some("a stale command was answered".into());
            return Ok(make(
                check::STALE_COMMAND,
                false,
                rule,
                format!(
                    "state {} (status {:#x}) published {:.2} ms after stale commands for states {olds:?} while state {k} was current",
                    m.header.seq,
                    m.status,
                    Ctx::ms(at - sent)
                ),
            ));
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            return Ok(make(check::STALE_COMMAND, false, rule, format!("the driver exited ({st}) on a stale command; {}", tail(&s.driver))));
        }
        Got::Timeout => {}
    }
    // The genuine command is still in time.
    let sent = s.send(k, command_mode::CONTROL, 0, [0.0; 3])?;
    let check = match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
        Got::State(m, at) if m.header.seq == k + 1 && m.status & state_status::SAFE_TORQUE == 0 => make(
            check::STALE_COMMAND,
            true,
            rule,
            format!(
                "stale commands for states {olds:?} at state {k}: no state within {:.0} ms; the command for {k} then gave state {} (status {:#x}) after {:.2} ms",
                Ctx::ms(wait),
                m.header.seq,
                m.status,
                Ctx::ms(at - sent)
            ),
        ),
        Got::State(m, _) => {
            s.broken = Some("unexpected state after the stale commands".into());
            make(
                check::STALE_COMMAND,
                false,
                rule,
                format!("after the stale commands, the command for state {k} gave state {} with status {:#x}", m.header.seq, m.status),
            )
        }
        Got::Timeout => {
            s.broken = Some("no state after the stale commands".into());
            make(check::STALE_COMMAND, false, rule, format!("after the stale commands, no state answered the command for state {k}"))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::STALE_COMMAND, false, rule, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    Ok(check)
}

fn phase_bad(c: &mut Ctx, s: &mut Session) -> Result<Check, Abort> {
    let rule = rule_bad(c);
    if let Some(why) = &s.broken {
        return Ok(not_run(check::BAD_COMMAND, rule, why));
    }
    let big = 2.0 * rtarm_plant_sim::server::MAX_COMMAND_TORQUE_NM;
    let cases: [(&str, [f64; 3]); 3] =
        [("NaN", [f64::NAN, 0.0, 0.0]), ("+inf", [0.0, f64::INFINITY, 0.0]), ("2e4 N m", [0.0, 0.0, big])];
    let mut lines = Vec::new();
    let mut pass = true;
    for (what, tau) in cases {
        if s.tick(c, [0.0; 3])?.is_none() {
            pass = false;
            lines.push(format!("{what}: not run, lockstep broke before it"));
            break;
        }
        let k = s.cur.header.seq;
        let sent = s.send(k, command_mode::CONTROL, 0, tau)?;
        match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) => {
                let dt = at - sent;
                let ok = m.header.seq == k + 1
                    && m.status & state_status::SAFE_TORQUE != 0
                    && m.status & state_status::COMM_LOST == 0
                    && dt < c.deadline_ns;
                pass &= ok;
                lines.push(format!("{what}: state {} status {:#x} after {:.2} ms{}", m.header.seq, m.status, Ctx::ms(dt), if ok { "" } else { " (wrong)" }));
            }
            Got::Timeout => {
                pass = false;
                lines.push(format!("{what}: no state within {} ms", Ctx::ms(c.deadline_ns + c.slack_ns)));
                s.broken = Some("no state after a bad command".into());
                break;
            }
            Got::Exited(st) => {
                pass = false;
                lines.push(format!("{what}: the driver exited ({st}); {}", tail(&s.driver)));
                s.broken = Some("exited on a bad command".into());
                break;
            }
        }
    }
    // The next good command is applied again.
    if s.broken.is_none() {
        match s.tick(c, [0.0; 3])? {
            Some((m, _, _)) => lines.push(format!("then state {} status 0", m.header.seq)),
            None => {
                pass = false;
                lines.push(format!("then: {}", s.broken.clone().unwrap_or_default()));
            }
        }
    }
    Ok(make(check::BAD_COMMAND, pass, rule, lines.join("; ")))
}

fn phase_watchdog(c: &mut Ctx, s: &mut Session) -> Result<Vec<Check>, Abort> {
    let (rw, rl, rh, rr) = (rule_watchdog(c), rule_latch(c), rule_latch_holds(c), rule_reset(c));
    let mut out = Vec::new();
    // A fresh state, then silence.
    if s.tick(c, [0.0; 3])?.is_none() {
        let why = s.broken.clone().unwrap_or_default();
        return Ok(vec![
            not_run(check::WATCHDOG_SAFE_TORQUE, rw, &why),
            not_run(check::WATCHDOG_LATCH, rl, &why),
            not_run(check::LATCH_HOLDS, rh, &why),
            not_run(check::RESET_CLEARS, rr, &why),
        ]);
    }
    let start_seq = s.cur.header.seq;
    let withheld = withhold(c, s)?;
    out.push(safe_torque_check(c, start_seq, &withheld, rw));
    let latched_at = withheld.misses.iter().position(|(m, _)| m.status & state_status::COMM_LOST != 0).map(|i| i + 1);
    out.push(latch_check(c, &withheld, latched_at, rl));
    if latched_at.is_none() || s.broken.is_some() {
        let why = if latched_at.is_none() { "COMM_LOST never latched".to_string() } else { s.broken.clone().unwrap_or_default() };
        out.push(not_run(check::LATCH_HOLDS, rh, &why));
        out.push(not_run(check::RESET_CLEARS, rr, &why));
        if latched_at.is_none() && s.broken.is_none() {
            // Commands were withheld; a good tick shows whether lockstep resumes.
            if s.tick(c, [0.0; 3])?.is_none() {
                s.broken.get_or_insert("lockstep did not resume after the withheld commands".into());
            }
        }
        return Ok(out);
    }
    let holds = phase_latch_holds(c, s, rh)?;
    let holds_pass = holds.pass;
    out.push(holds);
    if s.broken.is_some() {
        out.push(not_run(check::RESET_CLEARS, rr, s.broken.as_deref().unwrap_or("")));
        return Ok(out);
    }
    out.push(phase_reset(c, s, holds_pass, rr)?);
    Ok(out)
}

/// The states that came while commands were withheld.
struct Withheld {
    /// Each state and its time since the previous one, ns.
    misses: Vec<(JointState, u64)>,
    /// Why no further state came (the session is then broken).
    stop_note: Option<String>,
}

/// Withholds the command for up to latch-after + 3 periods, until a state
/// carries COMM_LOST.
fn withhold(c: &mut Ctx, s: &mut Session) -> Result<Withheld, Abort> {
    let limit = c.withheld_limit_ns();
    let mut misses: Vec<(JointState, u64)> = Vec::new();
    let mut stop_note: Option<String> = None;
    let mut prev_at = s.cur_at;
    for _ in 0..(c.latch_after + 3) {
        match s.recv_until(&mut c.audit, prev_at + limit)? {
            Got::State(m, at) => {
                misses.push((m, at - prev_at));
                prev_at = at;
                if m.status & state_status::COMM_LOST != 0 {
                    break;
                }
            }
            Got::Timeout => {
                stop_note = Some(format!(
                    "no state within {:.0} ms after state {} with the command withheld",
                    Ctx::ms(limit),
                    s.cur.header.seq
                ));
                s.broken = stop_note.clone();
                break;
            }
            Got::Exited(st) => {
                stop_note = Some(format!("the driver exited ({st}) with the command withheld; {}", tail(&s.driver)));
                s.broken = stop_note.clone();
                break;
            }
        }
    }
    Ok(Withheld { misses, stop_note })
}

/// `watchdog-safe-torque`: every withheld period's state, after state `start_seq`.
fn safe_torque_check(c: &Ctx, start_seq: u64, withheld: &Withheld, rw: String) -> Check {
    let (misses, stop_note) = (&withheld.misses, &withheld.stop_note);
    let (lo, hi) = (c.deadline_ns.saturating_sub(EARLY_TOLERANCE_NS), c.deadline_ns + c.slack_ns);
    let mut wrong = Vec::new();
    for (i, (m, dt)) in misses.iter().enumerate() {
        let mut w = Vec::new();
        if m.header.seq != start_seq + 1 + i as u64 {
            w.push(format!("seq {} (expected {})", m.header.seq, start_seq + 1 + i as u64));
        }
        if m.status & state_status::SAFE_TORQUE == 0 {
            w.push(format!("status {:#x} without SAFE_TORQUE", m.status));
        }
        if !(lo..=hi).contains(dt) {
            w.push(format!("after {:.2} ms", Ctx::ms(*dt)));
        }
        if !w.is_empty() && wrong.len() < 3 {
            wrong.push(format!("withheld period {}: {}", i + 1, w.join(", ")));
        }
    }
    let times: Vec<f64> = misses.iter().map(|(_, dt)| Ctx::ms(*dt)).collect();
    let (first, min, max) = (
        times.first().copied().unwrap_or(f64::NAN),
        times.iter().copied().fold(f64::INFINITY, f64::min),
        times.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    if misses.is_empty() {
        return make(check::WATCHDOG_SAFE_TORQUE, false, rw, stop_note.clone().unwrap_or_else(|| "no state".into()));
    }
    let pass = wrong.is_empty();
    let mut detail = format!(
        "first safe state {first:.2} ms after state {start_seq}; {} withheld periods {min:.2}..{max:.2} ms (bounds {:.1}..{:.1} ms)",
        misses.len(),
        Ctx::ms(lo),
        Ctx::ms(hi)
    );
    if !pass {
        detail.push_str(&format!("; {}", wrong.join("; ")));
    }
    if let Some(n) = stop_note {
        detail.push_str(&format!("; then {n}"));
    }
    with(make(check::WATCHDOG_SAFE_TORQUE, pass, rw, detail), &[("first_ms", first), ("min_ms", min), ("max_ms", max)])
}

/// `watchdog-latch`: COMM_LOST first on the state after miss `latched_at` (1-based).
fn latch_check(c: &Ctx, withheld: &Withheld, latched_at: Option<usize>, rl: String) -> Check {
    match latched_at {
        Some(n) => {
            let (m, _) = withheld.misses[n - 1];
            let pass = n as u32 == c.latch_after && m.status & state_status::SAFE_TORQUE != 0;
            with(
                make(
                    check::WATCHDOG_LATCH,
                    pass,
                    rl,
                    format!("COMM_LOST first on state {} after {n} missed commands (expected {}), status {:#x}", m.header.seq, c.latch_after, m.status),
                ),
                &[("misses", n as f64)],
            )
        }
        None => make(
            check::WATCHDOG_LATCH,
            false,
            rl,
            match &withheld.stop_note {
                Some(n) => format!("no COMM_LOST after {} missed commands (expected after {}); {n}", withheld.misses.len(), c.latch_after),
                None => format!("no COMM_LOST after {} missed commands (expected after {})", withheld.misses.len(), c.latch_after),
            },
        ),
    }
}

/// `latch-holds`: a CONTROL command answering the latched state.
fn phase_latch_holds(c: &mut Ctx, s: &mut Session, rh: String) -> Result<Check, Abort> {
    let limit = c.withheld_limit_ns();
    let k = s.cur.header.seq;
    let sent = s.send(k, command_mode::CONTROL, 0, [0.1, 0.0, 0.0])?;
    let holds = match s.recv_until(&mut c.audit, s.cur_at + limit)? {
        Got::State(m, at) => {
            let pass = m.status & state_status::COMM_LOST != 0;
            make(
                check::LATCH_HOLDS,
                pass,
                rh,
                format!("after a CONTROL command for latched state {k}: state {} status {:#x} after {:.2} ms", m.header.seq, m.status, Ctx::ms(at - sent)),
            )
        }
        Got::Timeout => {
            s.broken = Some("no state while latched".into());
            make(check::LATCH_HOLDS, false, rh, format!("no state within {:.0} ms while latched", Ctx::ms(limit)))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::LATCH_HOLDS, false, rh, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    Ok(holds)
}

/// `reset-clears`: a RESET command answering the current state, then a CONTROL
/// command; `holds_pass` tells whether the latch held on the CONTROL command before.
fn phase_reset(c: &mut Ctx, s: &mut Session, holds_pass: bool, rr: String) -> Result<Check, Abort> {
    let k = s.cur.header.seq;
    let was_latched = s.cur.status & state_status::COMM_LOST != 0;
    let sent = s.send(k, command_mode::RESET, 0, [0.0; 3])?;
    let reset = match s.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
        Got::State(m, at) => {
            let dt = at - sent;
            let cleared = m.header.seq == k + 1 && m.status & state_status::COMM_LOST == 0 && dt < c.deadline_ns;
            let mut detail =
                format!("RESET for state {k}{}: state {} status {:#x} after {:.2} ms", if was_latched { " (latched)" } else { "" }, m.header.seq, m.status, Ctx::ms(dt));
            let mut pass = cleared && was_latched;
            if cleared {
                match s.tick(c, [0.0; 3])? {
                    Some((m2, sent2, at2)) => {
                        detail.push_str(&format!("; then CONTROL: state {} status 0 after {:.2} ms", m2.header.seq, Ctx::ms(at2 - sent2)))
                    }
                    None => {
                        pass = false;
                        detail.push_str(&format!("; then CONTROL: {}", s.broken.clone().unwrap_or_default()));
                    }
                }
            } else {
                s.broken = Some("the reset did not clear the latch".into());
            }
            if !holds_pass && !was_latched {
                detail.push_str("; the latch had already cleared on a CONTROL command");
            }
            make(check::RESET_CLEARS, pass, rr, detail)
        }
        Got::Timeout => {
            s.broken = Some("no state after the reset".into());
            make(check::RESET_CLEARS, false, rr, format!("no state within {} ms of the RESET for state {k}", Ctx::ms(c.deadline_ns + c.slack_ns)))
        }
        Got::Exited(st) => {
            s.broken = Some("exited".into());
            make(check::RESET_CLEARS, false, rr, format!("the driver exited ({st}); {}", tail(&s.driver)))
        }
    };
    Ok(reset)
}

fn phase_shutdown_command(c: &mut Ctx, mut s: Session) -> Result<Check, Abort> {
    let rule = rule_shutdown_command();
    let k = s.cur.header.seq;
    let sent = s.send(k, command_mode::SAFE, command_flags::SHUTDOWN, [0.0; 3])?;
    let limit = sent + SHUTDOWN_LIMIT_MS * 1_000_000;
    let (last, others) = wait_shutdown_state(c, &mut s, limit, false)?;
    let remaining = Duration::from_nanos(limit.saturating_sub(clock::now_ns()));
    let exit = s.driver.wait_timeout(remaining)?;
    let exited_ms = Ctx::ms(clock::now_ns() - sent);
    let mut parts = Vec::new();
    let pass = judge_stop(&s, last, others, exit, sent, exited_ms, &format!("after the command for state {k}"), "after the command (stopped with SIGTERM/SIGKILL)", &mut parts);
    let clean = matches!(exit, Some(st) if st.success());
    end(c, s, clean.then_some("the shutdown-command stop"))?;
    Ok(with(make(check::SHUTDOWN_COMMAND, pass, rule, parts.join("; ")), &[("exit_ms", exited_ms)]))
}

/// The verdict on a stop that began at `since` (ns): a SHUTDOWN state came,
/// and the driver exited 0, within the limit. Describes both into `parts`.
#[allow(clippy::too_many_arguments)]
fn judge_stop(
    s: &Session,
    last: Option<(JointState, u64)>,
    others: u64,
    exit: Option<std::process::ExitStatus>,
    since: u64,
    exited_ms: f64,
    state_when: &str,
    still_running_when: &str,
    parts: &mut Vec<String>,
) -> bool {
    let mut pass = true;
    match last {
        Some((m, at)) => parts.push(format!("SHUTDOWN state {} (status {:#x}) {:.2} ms {state_when}", m.header.seq, m.status, Ctx::ms(at - since))),
        None => {
            pass = false;
            parts.push(format!("no state with the SHUTDOWN bit within {SHUTDOWN_LIMIT_MS} ms"));
        }
    }
    if others > 0 {
        parts.push(format!("{others} states without SHUTDOWN before it"));
    }
    match exit {
        Some(st) if st.success() => parts.push(format!("exit 0 after {exited_ms:.1} ms")),
        Some(st) => {
            pass = false;
            parts.push(format!("exited with {st}; {}", tail(&s.driver)));
        }
        None => {
            pass = false;
            parts.push(format!("still running {SHUTDOWN_LIMIT_MS} ms {still_running_when}"));
        }
    }
    pass
}

/// Waits for the state with the SHUTDOWN bit until `limit`; with `answer`,
/// answers other states with a zero CONTROL command and the SHUTDOWN state with
/// our last command (SAFE + SHUTDOWN). Returns it and how many other states came first.
fn wait_shutdown_state(c: &mut Ctx, s: &mut Session, limit: u64, answer: bool) -> Result<(Option<(JointState, u64)>, u64), Abort> {
    let mut others = 0;
    loop {
        match s.recv_until(&mut c.audit, limit)? {
            Got::State(m, at) if m.status & state_status::SHUTDOWN != 0 => {
                if answer {
                    s.send(m.header.seq, command_mode::SAFE, command_flags::SHUTDOWN, [0.0; 3])?;
                }
                return Ok((Some((m, at)), others));
            }
            Got::State(m, _) => {
                others += 1;
                if answer {
                    s.send(m.header.seq, command_mode::CONTROL, 0, [0.0; 3])?;
                }
            }
            Got::Timeout | Got::Exited(_) => return Ok((None, others)),
        }
    }
}

fn phase_sigterm(c: &mut Ctx) -> Result<Check, Abort> {
    let rule = rule_sigterm();
    let b = start(c, "driver-sigterm")?;
    let mut s = match b.session {
        Some(s) if s.broken.is_none() => s,
        Some(s) => {
            end(c, s, None)?;
            return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start: {}", b.startup.detail)));
        }
        None => return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start failed: {}", b.startup.detail))),
    };
    for _ in 0..SIGTERM_WARMUP_TICKS {
        if s.tick(c, [0.0; 3])?.is_none() {
            let why = s.broken.clone().unwrap_or_default();
            end(c, s, None)?;
            return Ok(make(check::SHUTDOWN_SIGTERM, false, rule, format!("second start: lockstep broke before the signal: {why}")));
        }
    }
    let k = s.cur.header.seq;
    let signalled = clock::now_ns();
    s.driver.terminate();
    let limit = signalled + SHUTDOWN_LIMIT_MS * 1_000_000;
    let (last, others) = wait_shutdown_state(c, &mut s, limit, true)?;
    let remaining = Duration::from_nanos(limit.saturating_sub(clock::now_ns()));
    let exit = s.driver.wait_timeout(remaining)?;
    let exited_ms = Ctx::ms(clock::now_ns() - signalled);
    let mut parts = vec![format!("SIGTERM at state {k}")];
    let pass = judge_stop(&s, last, others, exit, signalled, exited_ms, "after SIGTERM", "after SIGTERM (killed)", &mut parts);
    let clean = matches!(exit, Some(st) if st.success());
    end(c, s, clean.then_some("the SIGTERM stop"))?;
    Ok(with(make(check::SHUTDOWN_SIGTERM, pass, rule, parts.join("; ")), &[("exit_ms", exited_ms)]))
}

fn phase_residue(c: &mut Ctx) -> Result<Check, Abort> {
    let rule = rule_residue(c);
    let mut parts = Vec::new();
    let mut pass = true;
    if c.census.is_empty() {
        parts.push("no clean stop of the driver to inspect".to_string());
    }
    for (label, alive, dead) in &c.census {
        if *alive + *dead == 0 {
            parts.push(format!("after {label}: no node left"));
        } else {
            pass = false;
            parts.push(format!("after {label}: {alive} alive and {dead} dead nodes left"));
        }
    }
    let _ = rtarm_ipc::cleanup_domain(&c.ipc);
    let prefix = c.ipc.iceoryx2_prefix.clone().unwrap_or_default();
    let root = c.ipc.iceoryx2_root.clone().unwrap_or_default();
    let files = rtarm_ipc::domain_files(&prefix, &root);
    if files.is_empty() {
        parts.push(format!("after cleanup_domain no file with prefix {prefix} in /dev/shm or under the root"));
    } else {
        pass = false;
        let shown: Vec<String> = files.iter().take(3).map(|p| p.display().to_string()).collect();
        parts.push(format!("{} files left after cleanup_domain: {}", files.len(), shown.join(", ")));
    }
    let inspected = !c.census.is_empty();
    Ok(make(check::NO_RESIDUE, pass && inspected, rule, parts.join("; ")))
}
