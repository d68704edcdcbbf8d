//! Who may operate a cell: `--allow SUBJECT` turned into Zenoh's own access control, so the
//! decision is Zenoh's (checked on every message, before r4 sees it), not ours.
//!
//! The policy denies by default and allows:
//! - to anyone, everything one chunk below `r4/<cell>/` (statuses, tick log, references,
//!   events, the bridge's status, the schema, the liveliness token): watching stays open;
//! - to the listed subjects only, queries and replies below `r4/<cell>/control/` (the driver's
//!   control requests and the controllers' parameter requests).
//!
//! A client that is not listed never even learns that the control queryable exists, so its
//! request ends at once with no answer, which `r4 --remote` reports as "not allowed".

use r4_remote::Keys;
use serde_json::{Value, json};

/// One entry of the allow-list, in Zenoh's subject vocabulary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Subject {
    /// The bridge's network interface a client comes in through (`interface:eth1`).
    Interface(String),
    /// A user name of Zenoh's user/password authentication (`user:alice`).
    User(String),
    /// The common name of a client's TLS certificate (`cert:desk1.lab`).
    Cert(String),
    /// A Zenoh id (`zid:…`).
    Zid(String),
}

/// An allow-list entry that is not one.
#[derive(Debug)]
pub struct BadSubject(String);

impl std::fmt::Display for BadSubject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadSubject {}

impl std::str::FromStr for Subject {
    type Err = BadSubject;
    fn from_str(s: &str) -> Result<Subject, BadSubject> {
        let bad = || {
            BadSubject(format!(
                "`{s}` is not an allow-list entry: say interface:NAME, user:NAME, cert:COMMON_NAME or zid:ZENOH_ID"
            ))
        };
        let (kind, value) = s.split_once(':').ok_or_else(bad)?;
        if value.is_empty() {
            return Err(bad());
        }
        let v = value.to_string();
        Ok(match kind {
            "interface" => Subject::Interface(v),
            "user" => Subject::User(v),
            "cert" => Subject::Cert(v),
            "zid" => Subject::Zid(v),
            _ => return Err(bad()),
        })
    }
}

impl std::fmt::Display for Subject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Subject::Interface(v) => write!(f, "interface:{v}"),
            Subject::User(v) => write!(f, "user:{v}"),
            Subject::Cert(v) => write!(f, "cert:{v}"),
            Subject::Zid(v) => write!(f, "zid:{v}"),
        }
    }
}

impl Subject {
    fn json(&self, id: &str) -> Value {
        let (field, v) = match self {
            Subject::Interface(v) => ("interfaces", v),
            Subject::User(v) => ("usernames", v),
            Subject::Cert(v) => ("cert_common_names", v),
            Subject::Zid(v) => ("zids", v),
        };
        json!({ "id": id, field: [v] })
    }
}

/// Zenoh's `access_control` section for a cell and its allow-list.
pub fn access_control(keys: &Keys, allow: &[Subject]) -> Value {
    let every_message = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "declare_queryable",
        "reply",
        "liveliness_token",
        "declare_liveliness_subscriber",
        "liveliness_query",
    ];
    let operators: Vec<String> = (0..allow.len()).map(|i| format!("operator-{i}")).collect();
    let mut subjects = vec![json!({ "id": "anyone" })];
    subjects.extend(allow.iter().zip(&operators).map(|(s, id)| s.json(id)));
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            {
                "id": "watch",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": every_message,
                "key_exprs": [keys.watch_all()],
            },
            {
                "id": "operate",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": ["query", "declare_queryable", "reply"],
                "key_exprs": [keys.control_all()],
            },
        ],
        "subjects": subjects,
        "policies": [
            { "rules": ["watch"], "subjects": ["anyone"] },
            { "rules": ["operate"], "subjects": operators },
        ],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_parse_and_print_back() {
        for s in ["interface:eth1", "user:alice", "cert:desk1.lab", "zid:a1b2"] {
            assert_eq!(s.parse::<Subject>().unwrap().to_string(), s);
        }
        for bad in ["eth1", "interface:", "host:x"] {
            let e = bad.parse::<Subject>().unwrap_err().to_string();
            assert!(e.contains("interface:NAME"), "{e}");
        }
    }

    #[test]
    fn the_policy_is_one_zenoh_accepts() {
        let keys = Keys::new(&r4_remote::Cell::new("c1").unwrap());
        let allow = [
            "interface:eth1".parse().unwrap(),
            "user:alice".parse().unwrap(),
        ];
        let acl = access_control(&keys, &allow);
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.to_string()).unwrap();
        assert_eq!(c.get_json("access_control/enabled").unwrap(), "true");
        assert_eq!(
            acl["policies"][1]["subjects"],
            json!(["operator-0", "operator-1"])
        );
        assert_eq!(
            acl["subjects"][2],
            json!({"id": "operator-1", "usernames": ["alice"]})
        );
        assert_eq!(acl["rules"][1]["key_exprs"], json!(["r4/c1/control/**"]));
    }
}
