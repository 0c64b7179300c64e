//! One start of the driver with our controller side: the [`Session`] (our
//! ports, the driver process, the lockstep timer grid), the per-state field
//! [`Audit`], the checks of the driver's services, and the start and end of a
//! driver (state 0, the node census after a clean stop).

use crate::report::{make, with, Check};
use crate::rules::{rule_services, rule_startup, KNOWN_STATUS, T_S_TOLERANCE_S};
use crate::{check, Abort, Ctx};
use iceoryx2::prelude::{ipc, BackpressureStrategy, CallbackProgression, MessagingPattern, ServiceName, ZeroCopySend};
use iceoryx2::service::Service as _;
use rtarm_ipc::{clock, Inbox, Node, Outbox, PubSubSettings, Received, WakeStrategy};
use rtarm_protocol::{command_mode, state_status, Header, Instance, JointState, TorqueCommand, PROTOCOL_VERSION};
use rtarm_scenario::driver::Driver;
use std::process::ExitStatus;
use std::time::Duration;

// ---------------------------------------------------------------------------
// Per-state audit.

pub(crate) struct Audit {
    id: u32,
    instance: String,
    period_s: f64,
    pub(crate) states: u64,
    pub(crate) bad: u64,
    pub(crate) first: Vec<String>,
}

impl Audit {
    pub(crate) fn new(id: u32, instance: &Instance, period_s: f64) -> Self {
        Self { id, instance: instance.as_str().to_string(), period_s, states: 0, bad: 0, first: Vec::new() }
    }

    pub(crate) fn look(&mut self, s: &JointState) {
        self.states += 1;
        if let Some(why) = field_problem(s, self.id, &self.instance, self.period_s) {
            self.bad += 1;
            if self.first.len() < 3 {
                self.first.push(format!("state {}: {why}", s.header.seq));
            }
        }
    }
}

/// The first thing wrong with a state's fields, if any.
fn field_problem(s: &JointState, id: u32, instance: &str, period_s: f64) -> Option<String> {
    if s.header.protocol_version != PROTOCOL_VERSION {
        return Some(format!("protocol_version {} (ours is {PROTOCOL_VERSION})", s.header.protocol_version));
    }
    if s.header.instance_id != id {
        return Some(format!("instance_id {:#010x} (FNV-1a of {instance:?} is {id:#010x})", s.header.instance_id));
    }
    if s.session == 0 {
        return Some("session 0 (must be nonzero)".into());
    }
    if s.status & !KNOWN_STATUS != 0 {
        return Some(format!("unknown status bits {:#x}", s.status & !KNOWN_STATUS));
    }
    let fields: [(&str, &[f64]); 5] =
        [("t_s", std::slice::from_ref(&s.t_s)), ("theta", &s.theta), ("theta_dot", &s.theta_dot), ("x", &s.x), ("x_dot", &s.x_dot)];
    for (name, v) in fields {
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Some(format!("{name} holds {x}"));
        }
    }
    let expected = s.header.seq as f64 * period_s;
    if s.status & (state_status::SHUTDOWN | state_status::PLANT_FAULT) == 0 && (s.t_s - expected).abs() > T_S_TOLERANCE_S {
        return Some(format!("t_s = {} s, expected seq x T = {expected} s", s.t_s));
    }
    None
}

// ---------------------------------------------------------------------------
// One start of the driver with our controller side.

pub(crate) enum Got {
    State(JointState, u64),
    Timeout,
    Exited(ExitStatus),
}

pub(crate) struct Session {
    // Field order is drop order: our ports, our node, then the driver.
    pub(crate) states: Inbox<JointState>,
    commands: Outbox<TorqueCommand>,
    node: Node,
    pub(crate) driver: Driver,
    id: u32,
    cmd_seq: u64,
    /// The last state received and its arrival time.
    pub(crate) cur: JointState,
    pub(crate) cur_at: u64,
    /// Why the session is no longer in lockstep (then it is not reused).
    pub(crate) broken: Option<String>,
    /// Timer grid of paced commands.
    pub(crate) grid_t0: u64,
    pub(crate) grid_k: u64,
}

impl Session {
    pub(crate) fn send(&mut self, state_seq: u64, mode: u32, flags: u32, tau: [f64; 3]) -> Result<u64, Abort> {
        let now = clock::now_ns();
        let cmd = TorqueCommand { header: Header::new(self.id, self.cmd_seq, now), state_seq, mode, flags, tau };
        self.cmd_seq += 1;
        self.commands.send(&cmd)?;
        Ok(now)
    }

    /// Sends a command answering the current state at the next slot of the timer grid.
    pub(crate) fn send_paced(&mut self, period_ns: u64, mode: u32, tau: [f64; 3]) -> Result<u64, Abort> {
        self.grid_k += 1;
        let due = self.grid_t0 + self.grid_k * period_ns;
        let now = clock::now_ns();
        if due + period_ns < now || due < self.cur_at {
            // Far behind (a withheld phase) or the grid is older than the state: restart it here.
            self.grid_t0 = now.max(self.cur_at);
            self.grid_k = 0;
        } else if due > now {
            clock::sleep_until_ns(due);
        }
        self.send(self.cur.header.seq, mode, 0, tau)
    }

    /// Waits for the next state until `deadline_ns` (our monotonic clock),
    /// watching the driver process; every state is audited and becomes current.
    pub(crate) fn recv_until(&mut self, audit: &mut Audit, deadline_ns: u64) -> Result<Got, Abort> {
        loop {
            let now = clock::now_ns();
            let chunk = deadline_ns.min(now + 50_000_000);
            match self.states.recv_until(chunk, None)? {
                Received::Message(m) => {
                    let at = clock::now_ns();
                    audit.look(&m);
                    self.cur = m;
                    self.cur_at = at;
                    return Ok(Got::State(m, at));
                }
                Received::Shutdown => return Err(Abort::Interrupted),
                Received::Timeout => {
                    if let Some(st) = self.driver.try_wait()? {
                        // One last look: it may have published before it went.
                        if let Some(m) = self.states.try_recv()? {
                            let at = clock::now_ns();
                            audit.look(&m);
                            self.cur = m;
                            self.cur_at = at;
                            return Ok(Got::State(m, at));
                        }
                        return Ok(Got::Exited(st));
                    }
                    if clock::now_ns() >= deadline_ns {
                        return Ok(Got::Timeout);
                    }
                }
            }
        }
    }

    /// One good lockstep tick: a paced CONTROL command, the next state in
    /// sequence within deadline + slack, no status bit. `None` marks the session broken.
    pub(crate) fn tick(&mut self, c: &mut Ctx, tau: [f64; 3]) -> Result<Option<(JointState, u64, u64)>, Abort> {
        let expect = self.cur.header.seq + 1;
        let sent = self.send_paced(c.period_ns, command_mode::CONTROL, tau)?;
        let why = match self.recv_until(&mut c.audit, sent + c.deadline_ns + c.slack_ns)? {
            Got::State(m, at) if m.header.seq == expect && m.status == 0 => return Ok(Some((m, sent, at))),
            Got::State(m, _) => format!("state {} with status {:#x} after command for {}", m.header.seq, m.status, expect - 1),
            Got::Timeout => format!("no state within {} ms of the command for state {}", Ctx::ms(c.deadline_ns + c.slack_ns), expect - 1),
            Got::Exited(st) => format!("the driver exited ({st}) waiting for state {expect}"),
        };
        self.broken.get_or_insert(why);
        Ok(None)
    }
}

pub(crate) fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: only reads the name our own derive gave the type.
    unsafe { <T as ZeroCopySend>::type_name() }
}

fn service_name(name: &str) -> Result<ServiceName, Abort> {
    ServiceName::new(name).map_err(|e| Abort::Setup(format!("service name {name:?}: {e:?}")))
}

fn exists(c: &Ctx, name: &str, pattern: MessagingPattern) -> Result<bool, Abort> {
    ipc::Service::does_exist(&service_name(name)?, &c.ice, pattern)
        .map_err(|e| Abort::Setup(format!("cannot look up service {name:?}: {e:?}")))
}

/// How a publish-subscribe service's static config differs from the contract's.
fn pubsub_mismatches<T: ZeroCopySend>(c: &Ctx, name: &str) -> Result<Vec<String>, Abort> {
    let details = ipc::Service::details(&service_name(name)?, &c.ice, MessagingPattern::PublishSubscribe)
        .map_err(|e| Abort::Setup(format!("cannot read service {name:?}: {e:?}")))?;
    let Some(d) = details else { return Ok(vec![format!("{name} does not exist")]) };
    let s = d.static_details.publish_subscribe();
    let p = &s.message_type_details().payload;
    let mut out = Vec::new();
    let want = PubSubSettings::LOCKSTEP;
    let mut cmp = |what: &str, got: String, want: String| {
        if got != want {
            out.push(format!("{name}: {what} {got} (contract: {want})"));
        }
    };
    cmp("payload type name", p.type_name().to_string(), type_name::<T>().to_string());
    cmp("payload size", p.size().to_string(), std::mem::size_of::<T>().to_string());
    cmp("payload alignment", p.alignment().to_string(), std::mem::align_of::<T>().to_string());
    cmp("subscriber max buffer size", s.subscriber_max_buffer_size().to_string(), want.subscriber_max_buffer_size.to_string());
    cmp("history size", s.history_size().to_string(), want.history_size.to_string());
    cmp("safe overflow", s.has_safe_overflow().to_string(), want.safe_overflow.to_string());
    cmp("max publishers", s.max_publishers().to_string(), want.max_publishers.to_string());
    cmp("max subscribers", s.max_subscribers().to_string(), want.max_subscribers.to_string());
    cmp("max nodes", s.max_nodes().to_string(), want.max_nodes.to_string());
    cmp(
        "subscriber max borrowed samples",
        s.subscriber_max_borrowed_samples().to_string(),
        want.subscriber_max_borrowed_samples.to_string(),
    );
    Ok(out)
}

fn event_mismatches(c: &Ctx, name: &str) -> Result<Vec<String>, Abort> {
    use rtarm_protocol::event_service as e;
    let details = ipc::Service::details(&service_name(name)?, &c.ice, MessagingPattern::Event)
        .map_err(|err| Abort::Setup(format!("cannot read service {name:?}: {err:?}")))?;
    let Some(d) = details else { return Ok(vec![format!("{name} does not exist")]) };
    let s = d.static_details.event();
    let mut out = Vec::new();
    for (what, got, want) in [
        ("max notifiers", s.max_notifiers(), e::MAX_NOTIFIERS),
        ("max listeners", s.max_listeners(), e::MAX_LISTENERS),
        ("max nodes", s.max_nodes(), e::MAX_NODES),
    ] {
        if got != want {
            out.push(format!("{name}: {what} {got} (contract: {want})"));
        }
    }
    Ok(out)
}

pub(crate) fn tail(d: &Driver) -> String {
    let t = d.log_tail(3).replace('\n', " | ");
    if t.is_empty() {
        format!("log {} is empty", d.log_path().display())
    } else {
        format!("log {}: {t}", d.log_path().display())
    }
}

/// What a start of the driver came to.
pub(crate) struct Start {
    pub(crate) session: Option<Session>,
    pub(crate) services: Check,
    pub(crate) startup: Check,
}

/// Starts the driver and our side, up to state 0.
pub(crate) fn start(c: &mut Ctx, label: &str) -> Result<Start, Abort> {
    c.starts += 1;
    let mut driver = Driver::start(&c.program, &c.cfg, &c.work_dir, label)?;
    c.logs.push(driver.log_path().to_path_buf());
    // 1. The driver creates its services.
    let problems = match await_services(c, &mut driver)? {
        Ok(problems) => problems,
        Err(failed) => return Ok(failed),
    };
    // 2. Our side, with the contract's types and settings.
    let (s, probe, subscribed) = match open_our_side(c, driver)? {
        Ok(opened) => opened,
        Err(failed) => return Ok(failed),
    };
    // 3. State 0 within the startup timeout.
    first_state(c, s, probe, subscribed, problems)
}

/// A start that came to nothing: `services` and `startup` fail with these details.
fn failed(c: &Ctx, services: String, startup: String) -> Start {
    Start {
        session: None,
        services: make(check::SERVICES, false, rule_services(c), services),
        startup: make(check::STARTUP, false, rule_startup(c), startup),
    }
}

/// Waits for the driver's state service (within the startup timeout), then
/// its command service (half a second more); returns how the services differ
/// from the contract's, or the failed start.
fn await_services(c: &Ctx, driver: &mut Driver) -> Result<Result<Vec<String>, Start>, Abort> {
    let state_service = c.instance.state_service();
    let command_service = c.instance.command_service();
    let started = clock::now_ns();
    loop {
        if rtarm_ipc::shutdown::requested() {
            return Err(Abort::Interrupted);
        }
        if exists(c, &state_service, MessagingPattern::PublishSubscribe)? {
            break;
        }
        if let Some(st) = driver.try_wait()? {
            let why = format!("the driver exited ({st}) {:.0} ms after its start without creating {state_service}; {}", Ctx::ms(clock::now_ns() - started), tail(driver));
            return Ok(Err(failed(c, why.clone(), format!("no state 0: {why}"))));
        }
        if clock::now_ns() >= started + c.startup_ns {
            let why = format!("no {state_service} within {} ms of the driver's start", c.startup_ns / 1_000_000);
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(Err(failed(c, format!("{why}; {}", tail(driver)), format!("no state 0: {why}"))));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // The command service normally appears with it; allow it half a second more.
    let mut problems: Vec<String> = Vec::new();
    let cmd_deadline = clock::now_ns() + 500_000_000;
    while !exists(c, &command_service, MessagingPattern::PublishSubscribe)? {
        if clock::now_ns() >= cmd_deadline {
            problems.push(format!("the driver did not create {command_service} (we did)"));
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    problems.extend(pubsub_mismatches::<JointState>(c, &state_service)?);
    if exists(c, &command_service, MessagingPattern::PublishSubscribe)? {
        problems.extend(pubsub_mismatches::<TorqueCommand>(c, &command_service)?);
    }
    if exists(c, &c.instance.state_event(), MessagingPattern::Event)? {
        problems.extend(event_mismatches(c, &c.instance.state_event())?);
    } else {
        problems.push(format!("the driver did not create {} (we did)", c.instance.state_event()));
    }
    Ok(Ok(problems))
}

/// Opens our node, command publisher, state-ready probe and state subscriber;
/// returns the session, the probe and when our subscriber connected, or the
/// failed start (the driver stopped).
fn open_our_side(c: &Ctx, mut driver: Driver) -> Result<Result<(Session, Probe, u64), Start>, Abort> {
    let state_service = c.instance.state_service();
    let command_service = c.instance.command_service();
    let node = rtarm_ipc::open_node(&c.ipc, "rtarm-conformance")?;
    let opened = (|| -> Result<_, rtarm_ipc::IpcError> {
        let commands = Outbox::<TorqueCommand>::open(
            &node,
            &command_service,
            Some(&c.instance.command_event()),
            PubSubSettings::LOCKSTEP,
            BackpressureStrategy::DiscardData,
        )?;
        Ok(commands)
    })();
    let commands = match opened {
        Ok(x) => x,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(Err(failed(c, format!("cannot open the command side: {e}"), "not run: the services could not be opened".into())));
        }
    };
    let probe = open_probe(&node, &c.instance.state_event());
    let probe = match probe {
        Ok(p) => p,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(Err(failed(c, format!("cannot listen on {}: {e}", c.instance.state_event()), "not run: the services could not be opened".into())));
        }
    };
    let states = match Inbox::<JointState>::open(
        &node,
        &state_service,
        Some(&c.instance.state_event()),
        PubSubSettings::LOCKSTEP,
        WakeStrategy::Event,
        0,
    ) {
        Ok(s) => s,
        Err(e) => {
            let _ = driver.stop(Duration::from_secs(2));
            return Ok(Err(failed(c, format!("cannot subscribe to {state_service}: {e}"), "not run: the services could not be opened".into())));
        }
    };
    let subscribed = clock::now_ns();
    let s = Session {
        states,
        commands,
        node,
        driver,
        id: c.id,
        cmd_seq: 0,
        cur: JointState::default(),
        cur_at: subscribed,
        broken: None,
        grid_t0: 0,
        grid_k: 0,
    };
    Ok(Ok((s, probe, subscribed)))
}

/// Waits for state 0 (within the startup timeout after `subscribed`) and its
/// notification on `probe`; judges `startup`, and `services` with the
/// `problems` found so far.
fn first_state(c: &mut Ctx, mut s: Session, probe: Probe, subscribed: u64, mut problems: Vec<String>) -> Result<Start, Abort> {
    let state_service = c.instance.state_service();
    let command_service = c.instance.command_service();
    let first = s.recv_until(&mut c.audit, subscribed + c.startup_ns)?;
    // The sample can be seen a moment before its notification is sent: give
    // the notification 100 ms once the state is there.
    let notified = match (&first, probe.1.try_wait(|_| {}).unwrap_or(0)) {
        (Got::State(..), 0) => probe.1.timed_wait(|_| {}, Duration::from_millis(100)).unwrap_or(0),
        (_, n) => n,
    };
    drop(probe);
    let (m, at) = match first {
        Got::State(m, at) => (m, at),
        Got::Timeout => {
            let why = format!("no state within {} ms of our subscriber's connection", c.startup_ns / 1_000_000);
            let _ = s.driver.stop(Duration::from_secs(2));
            let t = tail(&s.driver);
            problems.push(format!("no state 0 to check the notification with; {t}"));
            return Ok(failed(c, problems.join("; "), format!("{why}; {t}")));
        }
        Got::Exited(st) => {
            let why = format!("the driver exited ({st}) before publishing state 0; {}", tail(&s.driver));
            problems.push("no state 0 to check the notification with".into());
            return Ok(failed(c, problems.join("; "), why));
        }
    };
    let (startup, valid) = startup_check(c, &m, Ctx::ms(at - subscribed));
    if notified == 0 {
        problems.push(format!("no notification on {} within 100 ms of state 0", c.instance.state_event()));
    }
    if s.states.publishers() == 0 {
        problems.push(format!("no publisher connected to {state_service}"));
    }
    if s.commands.subscribers() == 0 {
        problems.push(format!("no subscriber connected to {command_service}"));
    }
    let services = services_check(c, problems);
    s.grid_t0 = at;
    if !valid {
        s.broken = Some("state 0 was not valid".into());
    }
    Ok(Start { session: Some(s), services, startup })
}

/// The `startup` check of state 0, which arrived `after_ms` after our
/// subscriber connected, and whether state 0 was valid.
fn startup_check(c: &Ctx, m: &JointState, after_ms: f64) -> (Check, bool) {
    let ru = rule_startup(c);
    let mut wrong: Vec<String> = Vec::new();
    if m.header.seq != 0 {
        wrong.push(format!("first state has seq {}", m.header.seq));
    }
    if let Some(p) = field_problem(m, c.id, c.instance.as_str(), c.period_s) {
        wrong.push(p);
    }
    if m.status != 0 {
        wrong.push(format!("status {:#x} (nothing has been applied yet: 0)", m.status));
    }
    let startup = if wrong.is_empty() {
        with(
            make(
                check::STARTUP,
                true,
                ru,
                format!(
                    "state 0 {after_ms:.2} ms after our subscriber connected (bound {} ms): version {}, instance {:#010x}, \
                     session {:#010x}, status 0, t_s {}",
                    c.startup_ns / 1_000_000,
                    m.header.protocol_version,
                    m.header.instance_id,
                    m.session,
                    m.t_s
                ),
            ),
            &[("state0_after_ms", after_ms)],
        )
    } else {
        make(check::STARTUP, false, ru, format!("state 0 after {after_ms:.1} ms: {}", wrong.join("; ")))
    };
    (startup, wrong.is_empty())
}

/// The `services` check: PASS when nothing was found wrong with them.
fn services_check(c: &Ctx, problems: Vec<String>) -> Check {
    let rs = rule_services(c);
    if problems.is_empty() {
        make(
            check::SERVICES,
            true,
            rs,
            format!(
                "{} ({}, {} B) and {} ({}, {} B) created by the driver with the contract's \
                 settings, opened with ours; state-ready notified",
                c.instance.state_service(),
                type_name::<JointState>(),
                std::mem::size_of::<JointState>(),
                c.instance.command_service(),
                type_name::<TorqueCommand>(),
                std::mem::size_of::<TorqueCommand>()
            ),
        )
    } else {
        make(check::SERVICES, false, rs, problems.join("; "))
    }
}

type Probe = (iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, iceoryx2::port::listener::Listener<ipc::Service>);

/// A listener of its own on the state-ready event, to see state 0 notified.
fn open_probe(node: &Node, name: &str) -> Result<Probe, String> {
    use rtarm_protocol::event_service as e;
    let n = ServiceName::new(name).map_err(|err| format!("{err:?}"))?;
    let f = node
        .service_builder(&n)
        .event()
        .max_notifiers(e::MAX_NOTIFIERS)
        .max_listeners(e::MAX_LISTENERS)
        .max_nodes(e::MAX_NODES)
        .open_or_create()
        .map_err(|err| format!("{err:?}"))?;
    let l = f.listener_builder().create().map_err(|err| format!("{err:?}"))?;
    Ok((f, l))
}

/// Stops a session's driver (if it still runs) and our side; after a clean
/// stop the domain's nodes are counted for the residue check.
pub(crate) fn end(c: &mut Ctx, s: Session, label: Option<&str>) -> Result<(), Abort> {
    let Session { states, commands, node, mut driver, .. } = s;
    // Our side first: a driver waiting for our last command sees us leave.
    drop((states, commands, node));
    let st = driver.stop(Duration::from_secs(2))?;
    if let (Some(label), true) = (label, st.success()) {
        let (alive, dead) = census(c)?;
        c.census.push((label.to_string(), alive, dead));
    }
    // Whatever it left (a killed driver leaves its node behind): gone before the next start.
    let _ = rtarm_ipc::cleanup_domain(&c.ipc);
    Ok(())
}

fn census(c: &Ctx) -> Result<(usize, usize), Abort> {
    let (mut alive, mut dead) = (0usize, 0usize);
    iceoryx2::node::Node::<ipc::Service>::list(&c.ice, |state| {
        match state {
            iceoryx2::node::NodeState::Dead(_) => dead += 1,
            _ => alive += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| Abort::Setup(format!("cannot list the nodes of the domain: {e:?}")))?;
    Ok((alive, dead))
}


/// A session usable for the next phase: `s` if still in lockstep, else a fresh start.
pub(crate) fn usable(c: &mut Ctx, s: Option<Session>, label: &str) -> Result<Result<Session, String>, Abort> {
    if let Some(s) = s {
        if s.broken.is_none() {
            return Ok(Ok(s));
        }
        let why = s.broken.clone().unwrap_or_default();
        end(c, s, None)?;
        tracing::info!("restarting the driver for the next phase: {why}");
    }
    let st = start(c, label)?;
    match st.session {
        Some(s) if s.broken.is_none() => Ok(Ok(s)),
        Some(s) => {
            end(c, s, None)?;
            Ok(Err(format!("restart {label}: {}", st.startup.detail)))
        }
        None => Ok(Err(format!("restart {label} failed: {}", st.startup.detail))),
    }
}
