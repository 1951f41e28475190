//! `ground certs`: what a secured link needs, in one directory — a certificate authority, the
//! router's certificate and key (for the names it is reached by), a user/password dictionary,
//! and four ready zenoh configurations: the router (TLS, the dictionary, access control), a
//! vehicle (one per vehicle id), the ground station and a viewer.
//!
//! Access control (the router denies what no rule allows):
//! - a vehicle may publish, declare its liveliness token and answer recovery queries only
//!   under its own `<prefix>/<vehicle>/**` (and the `@adv` chunks zenoh-ext adds there, which
//!   `**` does not match); it learns of the ground's subscriptions and recovery queries (without
//!   that its client would never send a put);
//! - the ground station may do everything under `<prefix>/**` (it records, replays, marks);
//! - a viewer may only read: subscribe, query, watch liveliness.

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    #[error("certificate: {0}")]
    Cert(#[from] rcgen::Error),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{0}")]
    Input(String),
}

/// What to write.
#[derive(Debug, Clone)]
pub struct CertsOptions {
    pub out: PathBuf,
    /// Names (DNS) and addresses the router is reached by.
    pub hosts: Vec<String>,
    pub vehicles: Vec<String>,
    pub prefix: String,
    pub port: u16,
    /// Replace files already there.
    pub force: bool,
}

/// What was written.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Written {
    pub dir: String,
    pub files: Vec<String>,
    /// user → configuration file.
    pub users: Vec<(String, String)>,
}

fn password() -> Result<String, CertsError> {
    use std::io::Read as _;
    let mut b = [0u8; 18];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .map_err(|source| CertsError::Io {
            path: "/dev/urandom".into(),
            source,
        })?;
    // base64url without padding: no character a dictionary line or JSON5 would mind.
    Ok(shared::messages::base64(&b)
        .replace('+', "-")
        .replace('/', "_"))
}

fn today() -> (i32, u8, u8) {
    let t = shared::time::format_utc(onboard::telemetry::unix_ns() as i64);
    let year = t.get(0..4).and_then(|s| s.parse().ok()).unwrap_or(2026);
    let part = |r: std::ops::Range<usize>| t.get(r).and_then(|s| s.parse::<u8>().ok());
    (year, part(5..7).unwrap_or(1), part(8..10).unwrap_or(1))
}

/// Rules, subjects and policies of the router's access control.
fn access_control(prefix: &str, vehicles: &[String]) -> serde_json::Value {
    use serde_json::json;
    let all = json!([
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber"
    ]);
    let read_in = json!([
        "declare_subscriber",
        "query",
        "declare_liveliness_subscriber",
        "liveliness_query"
    ]);
    let read_out = json!([
        "put",
        "delete",
        "reply",
        "liveliness_token",
        "declare_queryable"
    ]);
    let everything = json!([format!("{prefix}/**"), format!("{prefix}/*/*/@adv/**")]);
    let mut rules = vec![
        json!({"id": "ground-all", "messages": all, "flows": ["ingress", "egress"],
               "permission": "allow", "key_exprs": everything}),
        json!({"id": "viewer-asks", "messages": read_in, "flows": ["ingress"],
               "permission": "allow", "key_exprs": everything}),
        json!({"id": "viewer-hears", "messages": read_out, "flows": ["egress"],
               "permission": "allow", "key_exprs": everything}),
    ];
    let mut subjects = vec![
        json!({"id": "ground", "usernames": ["ground"]}),
        json!({"id": "viewer", "usernames": ["viewer"]}),
    ];
    // A viewer's query may reach the vehicles (history, recovery), but never a parameter
    // change: deny wins over allow for the keys it includes.
    rules.push(
        json!({"id": "viewer-sets-nothing", "messages": ["query"], "flows": ["ingress"],
                      "permission": "deny", "key_exprs": [format!("{prefix}/*/param/set/**")]}),
    );
    let mut policies = vec![
        json!({"rules": ["ground-all"], "subjects": ["ground"]}),
        json!({"rules": ["viewer-asks", "viewer-hears", "viewer-sets-nothing"],
               "subjects": ["viewer"]}),
    ];
    for v in vehicles {
        let own = json!([
            format!("{prefix}/{v}/**"),
            format!("{prefix}/{v}/*/@adv/**")
        ]);
        rules.push(json!({
            "id": format!("vehicle-{v}-publishes"),
            "messages": ["put", "delete", "declare_queryable", "reply", "liveliness_token",
                         "declare_subscriber", "declare_liveliness_subscriber"],
            "flows": ["ingress"], "permission": "allow", "key_exprs": own
        }));
        // The ground's subscriptions and recovery queries reach the vehicle. Access control
        // matches a declaration by the rules' keys that include it, and the ground subscribes
        // to `<prefix>/*/*`: these rules cover the whole prefix (they reveal interest, nothing
        // else; the vehicle cannot subscribe or query).
        rules.push(json!({
            "id": format!("vehicle-{v}-hears"),
            "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber",
                         "liveliness_query"],
            "flows": ["egress"], "permission": "allow", "key_exprs": everything
        }));
        subjects.push(json!({"id": format!("vehicle-{v}"), "usernames": [format!("vehicle-{v}")]}));
        policies.push(json!({
            "rules": [format!("vehicle-{v}-publishes"), format!("vehicle-{v}-hears")],
            "subjects": [format!("vehicle-{v}")]
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

fn write_file(path: &Path, text: &str, force: bool) -> Result<String, CertsError> {
    if path.exists() && !force {
        return Err(CertsError::Input(format!(
            "{} exists; give --force to replace it",
            path.display()
        )));
    }
    std::fs::write(path, text).map_err(|source| CertsError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(path.display().to_string())
}

/// A client's configuration: TLS to the router, its credentials.
fn client_config(dir: &Path, connect: &[String], user: &str, pass: &str) -> serde_json::Value {
    serde_json::json!({
        "mode": "client",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": dir.join("ca.pem")}},
            "auth": {"usrpwd": {"user": user, "password": pass}},
        },
    })
}

/// Writes the directory (see the module docs).
pub fn write(opts: &CertsOptions) -> Result<Written, CertsError> {
    if opts.hosts.is_empty() {
        return Err(CertsError::Input(
            "give the router's names with --host (a DNS name or an address clients connect to)"
                .into(),
        ));
    }
    for v in &opts.vehicles {
        if !shared::keys::valid_vehicle_id(v) {
            return Err(CertsError::Input(format!(
                "vehicle id {v:?} is not one key chunk"
            )));
        }
    }
    std::fs::create_dir_all(&opts.out).map_err(|source| CertsError::Io {
        path: opts.out.display().to_string(),
        source,
    })?;
    // Paths in the configurations are absolute: zenoh reads them relative to where it runs.
    let dir = std::fs::canonicalize(&opts.out).map_err(|source| CertsError::Io {
        path: opts.out.display().to_string(),
        source,
    })?;
    let (y, m, d) = today();
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "spinatt link CA");
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    ca_params.not_before = rcgen::date_time_ymd(y, m, d);
    ca_params.not_after = rcgen::date_time_ymd(y + 5, m, d.min(28));
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca_params.self_signed(&ca_key)?;
    let ca_key_pem = ca_key.serialize_pem();
    let issuer = Issuer::new(ca_params, ca_key);
    let mut params = CertificateParams::new(opts.hosts.clone())?;
    params
        .distinguished_name
        .push(DnType::CommonName, opts.hosts[0].as_str());
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    params.not_before = rcgen::date_time_ymd(y, m, d);
    params.not_after = rcgen::date_time_ymd(y + 2, m, d.min(28));
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &issuer)?;

    let f = opts.force;
    let mut files = vec![
        write_file(&dir.join("ca.pem"), &ca_cert.pem(), f)?,
        write_file(&dir.join("ca-key.pem"), &ca_key_pem, f)?,
        write_file(&dir.join("router.pem"), &cert.pem(), f)?,
        write_file(&dir.join("router-key.pem"), &key.serialize_pem(), f)?,
    ];
    let mut users: Vec<(String, String)> = Vec::new();
    let mut dictionary = String::new();
    let mut secrets = Vec::new();
    for user in opts
        .vehicles
        .iter()
        .map(|v| format!("vehicle-{v}"))
        .chain(["ground".to_string(), "viewer".to_string()])
    {
        let p = password()?;
        dictionary.push_str(&format!("{user}:{p}\n"));
        secrets.push((user, p));
    }
    files.push(write_file(&dir.join("users.txt"), &dictionary, f)?);
    let connect: Vec<String> = opts
        .hosts
        .iter()
        .take(1)
        .map(|h| format!("tls/{h}:{}", opts.port))
        .collect();
    let router = serde_json::json!({
        "mode": "router",
        "listen": {"endpoints": [format!("tls/0.0.0.0:{}", opts.port)]},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {
            "link": {"tls": {
                "listen_certificate": dir.join("router.pem"),
                "listen_private_key": dir.join("router-key.pem"),
            }},
            "auth": {"usrpwd": {"dictionary_file": dir.join("users.txt")}},
        },
        "access_control": access_control(&opts.prefix, &opts.vehicles),
    });
    let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).unwrap_or_default();
    files.push(write_file(&dir.join("router.json5"), &pretty(&router), f)?);
    for (user, p) in &secrets {
        let name = match user.as_str() {
            "ground" => "ground.json5".to_string(),
            "viewer" => "viewer.json5".to_string(),
            v => format!("{v}.json5"),
        };
        let path = dir.join(&name);
        files.push(write_file(
            &path,
            &pretty(&client_config(&dir, &connect, user, p)),
            f,
        )?);
        users.push((user.clone(), path.display().to_string()));
    }
    // The keys and passwords are secrets: only the owner reads them.
    #[cfg(unix)]
    for secret in ["ca-key.pem", "router-key.pem", "users.txt"]
        .iter()
        .map(|n| dir.join(n))
        .chain(users.iter().map(|(_, p)| PathBuf::from(p)))
    {
        use std::os::unix::fs::PermissionsExt as _;
        let _ = std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600));
    }
    Ok(Written {
        dir: dir.display().to_string(),
        files,
        users,
    })
}
