//! The parameter service as a Zenoh queryable on `<k>/params`.
//!
//! * `get`: a query without parameters. The answer is the controller's (gains in effect,
//!   live bounds, revision) as JSON.
//! * `set`: parameters name the gains, `<k>/params?k-s=0.5;sigma1=5` (all-or-nothing, as
//!   `rtarm param set`). Forwarded to the controller's request-response service only when
//!   the bridge runs with `--allow-param-set`; the controller's answer — accepted, or refused
//!   with its reason naming the field, the value and the bound — comes back unchanged.
//!
//! The answer to a request the controller saw is an ordinary reply (JSON, [`Answer`]) whatever
//! it decided; a request that never reached it — set not allowed, a malformed query, no
//! controller, no answer in time — is an error reply whose text says why.

use rtarm_daemon::params::{gain_index, ParamClient};
use rtarm_protocol::{gain, param_status, Instance, ParamResponse, N_GAINS, PARAM_NO_FIELD};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::Wait;

/// The JSON answer to a request the controller decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Answer {
    /// "accepted", "rejected" or "bad request" (`param_status`).
    pub status: &'static str,
    /// The refused gain's name, when one gain is at fault.
    pub field: Option<&'static str>,
    /// Why it was refused (empty when accepted).
    pub reason: String,
    pub revision: u32,
    pub effective_tick: u64,
    /// Gains in effect (after an accepted set, the new ones), by name.
    pub gains: BTreeMap<&'static str, f64>,
    /// Live bounds, inclusive.
    pub min: BTreeMap<&'static str, f64>,
    pub max: BTreeMap<&'static str, f64>,
}

impl Answer {
    pub fn of(r: &ParamResponse) -> Self {
        let by_name = |v: &[f64; N_GAINS]| gain::NAMES.iter().copied().zip(v.iter().copied()).collect();
        Self {
            status: match r.status {
                param_status::ACCEPTED => "accepted",
                param_status::REJECTED => "rejected",
                _ => "bad request",
            },
            field: (r.field != PARAM_NO_FIELD).then(|| gain::NAMES.get(r.field as usize).copied()).flatten(),
            reason: r.reason_str().into_owned(),
            revision: r.revision,
            effective_tick: r.effective_tick,
            gains: by_name(&r.gains),
            min: by_name(&r.min),
            max: by_name(&r.max),
        }
    }
}

/// What a query asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    Get,
    Set(Vec<(usize, f64)>),
}

/// The request of a query's parameters (`k-s=0.5;sigma1=5`; none: get). Errors name the
/// parameter and say what is expected.
pub fn parse<'a>(params: impl Iterator<Item = (&'a str, &'a str)>) -> Result<Request, String> {
    let mut changes: Vec<(usize, f64)> = Vec::new();
    for (name, value) in params {
        let i = gain_index(name.trim()).ok_or_else(|| format!("{name:?} is not a gain: one of {}", gain::NAMES.join(", ")))?;
        let v: f64 = value.trim().parse().map_err(|_| format!("{name} = {value:?} is not a number"))?;
        if changes.iter().any(|(j, _)| *j == i) {
            return Err(format!("{} is given twice", gain::NAMES[i]));
        }
        changes.push((i, v));
    }
    Ok(if changes.is_empty() { Request::Get } else { Request::Set(changes) })
}

/// Answers one query on `<k>/params`; never panics, and a failure to reply is logged.
pub fn answer(q: &Query, node: &rtarm_ipc::Node, instance: &Instance, allow_set: bool, timeout: Duration) {
    let outcome = decide(q, node, instance, allow_set, timeout);
    let sent = match outcome {
        Ok(a) => match serde_json::to_vec(&a) {
            Ok(json) => q.reply(q.key_expr().clone(), json).encoding(Encoding::APPLICATION_JSON).wait(),
            Err(e) => q.reply_err(format!("cannot encode the answer: {e}")).wait(),
        },
        Err(why) => {
            tracing::info!(query = %q.selector(), "parameter query refused: {why}");
            q.reply_err(why).encoding(Encoding::TEXT_PLAIN).wait()
        }
    };
    if let Err(e) = sent {
        tracing::warn!("cannot answer a parameter query: {e}");
    }
}

fn decide(q: &Query, node: &rtarm_ipc::Node, instance: &Instance, allow_set: bool, timeout: Duration) -> Result<Answer, String> {
    let request = parse(q.parameters().iter())?;
    if matches!(request, Request::Set(_)) && !allow_set {
        return Err("parameter changes are not allowed through this bridge (it runs without --allow-param-set)".into());
    }
    // A client per request: the controller may have restarted since the last one, and a
    // bridge holds no port of the parameter service while nobody asks.
    let mut client = ParamClient::open(node, instance)
        .map_err(|e| format!("no controller serves {} ({e})", instance.params_service()))?;
    if client.servers() == 0 {
        return Err(format!("no controller serves {}", instance.params_service()));
    }
    let r = match &request {
        Request::Get => client.get(timeout),
        Request::Set(changes) => client.set(changes, timeout),
    }
    .map_err(|e| format!("the controller did not answer: {e}"))?;
    Ok(Answer::of(&r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queries_parse_into_requests_and_bad_ones_say_why() {
        assert_eq!(parse(std::iter::empty()), Ok(Request::Get));
        assert_eq!(parse([("k-s", "0.5"), ("sigma1", "5")].into_iter()), Ok(Request::Set(vec![(gain::K_S, 0.5), (gain::SIGMA1, 5.0)])));
        assert_eq!(parse([("k_s", "1")].into_iter()), Ok(Request::Set(vec![(gain::K_S, 1.0)])));
        assert_eq!(parse([("kp", "1")].into_iter()), Err(format!("\"kp\" is not a gain: one of {}", gain::NAMES.join(", "))));
        assert_eq!(parse([("k-s", "fast")].into_iter()), Err("k-s = \"fast\" is not a number".into()));
        assert_eq!(parse([("k-s", "1"), ("k_s", "2")].into_iter()), Err("k-s is given twice".into()));
    }

    #[test]
    fn an_answer_names_its_gains_and_the_refused_field() {
        let mut r = ParamResponse { status: param_status::REJECTED, field: gain::K_S as u32, revision: 2, effective_tick: 7, ..Default::default() };
        r.gains = [1.0, 4.0, 8.0, 8.0, 1.0, 2.0];
        r.reason[..5].copy_from_slice(b"k-s =");
        let a = Answer::of(&r);
        assert_eq!((a.status, a.field, a.reason.as_str(), a.revision), ("rejected", Some("k-s"), "k-s =", 2));
        assert_eq!(a.gains["sigma2"], 8.0);
        assert_eq!(a.gains["k-s"], 2.0);
        let ok = Answer::of(&ParamResponse { status: param_status::ACCEPTED, ..Default::default() });
        assert_eq!((ok.status, ok.field), ("accepted", None));
    }
}
