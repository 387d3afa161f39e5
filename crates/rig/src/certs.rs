//! `blindswitch certs`: the certificates of a secured rig.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use blindswitch_bus::access;
use blindswitch_schemas::keys::RigId;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// Make the certificates of a secured rig: a CA and one certificate per identity.
///
/// Every session on a secured bus presents the certificate of its identity (its common name is
/// the identity and the rig, `policy@sim0`: made for the rig of --rig / --rig-id), and the hub
/// allows each identity, on its own rig's keys only, what the access table in
/// crates/bus/src/access.rs lists: only the policy (and the demonstrations' teacher) may
/// command the hand, only the supervisor may reset the world and start policies, the viewer
/// may only read. Each identity also gets a folder of its own, `bundles/<identity>/` (`ca.pem`,
/// its `.pem` and `.key`): copy that folder to the machine that runs it (e.g. the policy host)
/// and pass it as --tls-dir there; keep `ca.key` on the rig machine only. Keys are created
/// readable by their owner alone (mode 0600), certificates expire after --days, and
/// `certs rotate` issues new ones from the same CA before they do.
///
/// Examples:
///   blindswitch certs init --dir tls
///   blindswitch certs init --dir tls --hub-host rig.lab.example --hub-host 198.18.0.1
///   scp -r tls/bundles/policy gpu-host:tls     # the policy host's certificates
///   blindswitch certs rotate --dir tls --hub-host rig.lab.example
///   blindswitch certs list
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct CertsArgs {
    #[command(subcommand)]
    command: CertsCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CertsCommand {
    /// Make a CA and one certificate per identity into a folder.
    Init {
        /// The folder (created if missing).
        #[arg(long, default_value = "tls")]
        dir: PathBuf,
        /// A name or address sessions dial the hub by, beyond localhost and 127.0.0.1
        /// (repeatable); the hub's certificate must name it.
        #[arg(long = "hub-host")]
        hub_hosts: Vec<String>,
        /// Replace certificates already in the folder (the old CA stops being trusted).
        #[arg(long)]
        force: bool,
        /// Days each certificate is valid (the CA's: ten times as long).
        #[arg(long, default_value_t = 365)]
        days: u32,
    },
    /// Issue every identity a new certificate and key from the folder's CA (`ca.key`), e.g.
    /// before the old ones expire; sessions pick them up when they next connect.
    Rotate {
        /// The folder `certs init` made.
        #[arg(long, default_value = "tls")]
        dir: PathBuf,
        /// The hub's host names, as at `init` (beyond localhost and 127.0.0.1).
        #[arg(long = "hub-host")]
        hub_hosts: Vec<String>,
        /// Days each new certificate is valid.
        #[arg(long, default_value_t = 365)]
        days: u32,
    },
    /// The identities and what each may do.
    List,
}

/// `blindswitch certs`: makes, rotates or checks the rig's certificates.
pub fn certs(bus: &blindswitch_bus::cli::BusArgs, args: CertsArgs) -> anyhow::Result<()> {
    // Certificates name their rig: `policy@sim0` commands rig sim0 and no other.
    let rig = bus.profile()?.rig;
    match args.command {
        CertsCommand::Rotate { dir, hub_hosts, days } => {
            let written = rotate(&dir, &rig, &hub_hosts, days)?;
            println!(
                "certs: {written} new certificates from the CA in {} (valid {days} days)",
                dir.display()
            );
            println!("  copy each bundles/<identity>/ to the machine that runs it again");
            Ok(())
        }
        CertsCommand::Init { dir, hub_hosts, force, days } => {
            let written = init(&dir, &rig, &hub_hosts, force, days)?;
            println!("certs: a CA and {} certificates of rig {rig} in {}", written - 1, dir.display());
            println!("  ca.pem (trust), ca.key (keep on the rig machine), <identity>.pem + .key:");
            for id in crate::registry::access_table().identities() {
                println!("  {:<11} {}", id.name, id.role);
            }
            println!(
                "secure a profile with [zenoh.tls] dir = {:?} (see deploy/rigs/sim-secure.toml)",
                dir.display()
            );
            Ok(())
        }
        CertsCommand::List => {
            for id in crate::registry::access_table().identities() {
                let topics: Vec<String> = id.publishes.iter().map(|t| t.path()).collect();
                let serves: Vec<&str> = id.serves.iter().map(|q| q.path()).collect();
                let asks: Vec<&str> = id.asks.iter().map(|q| q.path()).collect();
                println!("{:<11} {}", id.name, id.role);
                if id.name == access::RELAY {
                    println!("{:<11}   may do what these may: {}", "", access::RELAY_CARRIES.join(", "));
                }
                for (what, list) in [
                    ("publishes", topics.join(", ")),
                    ("serves", serves.join(", ")),
                    ("asks", asks.join(", ")),
                ] {
                    if !list.is_empty() {
                        println!("{:<11}   {what}: {list}", "");
                    }
                }
            }
            println!("every identity may also subscribe to every topic, watch liveliness and ask counters");
            Ok(())
        }
    }
}

/// The CA's parameters: the same at `init` and at `rotate`, so a certificate issued later
/// names the issuer the rig's `ca.pem` is.
fn ca_params(days: u32) -> anyhow::Result<CertificateParams> {
    let mut params = CertificateParams::new(Vec::<String>::new()).context("CA parameters")?;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.distinguished_name.push(DnType::CommonName, "blindswitch rig CA");
    params.key_usages =
        vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    validity(&mut params, days.saturating_mul(10));
    Ok(params)
}

/// Valid from an hour ago (clocks of the lab's machines differ) for `days`.
fn validity(params: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::hours(1);
    params.not_after = now + time::Duration::days(i64::from(days.max(1)));
}

/// Writes `ca.pem`, `ca.key` and `<identity>.pem` / `.key` for every identity, and each
/// identity's bundle; returns how many certificates it wrote.
pub fn init(dir: &Path, rig: &RigId, hub_hosts: &[String], force: bool, days: u32) -> anyhow::Result<usize> {
    let ca_path = dir.join("ca.pem");
    if ca_path.exists() && !force {
        bail!("{} exists: pass --force to replace the rig's CA and every certificate", ca_path.display());
    }
    create_private_dir(dir)?;
    let params = ca_params(days)?;
    let ca_key = KeyPair::generate().context("generate the CA key")?;
    let ca_cert = params.self_signed(&ca_key).context("sign the CA")?;
    write(dir, "ca.pem", &ca_cert.pem(), false)?;
    write(dir, "ca.key", &ca_key.serialize_pem(), true)?;
    Ok(1 + issue(dir, rig, &ca_cert.pem(), Issuer::new(params, ca_key), hub_hosts, days)?)
}

/// New certificates and keys for every identity from the CA in `dir`.
pub fn rotate(dir: &Path, rig: &RigId, hub_hosts: &[String], days: u32) -> anyhow::Result<usize> {
    let read = |name: &str| {
        let path = dir.join(name);
        std::fs::read_to_string(&path)
            .with_context(|| format!("read {} (made by `blindswitch certs init`)", path.display()))
    };
    let ca_pem = read("ca.pem")?;
    let ca_key = KeyPair::from_pem(&read("ca.key")?)
        .with_context(|| format!("{}: not a private key", dir.join("ca.key").display()))?;
    issue(dir, rig, &ca_pem, Issuer::new(ca_params(days)?, ca_key), hub_hosts, days)
}

fn issue(
    dir: &Path,
    rig: &RigId,
    ca_pem: &str,
    issuer: Issuer<'_, KeyPair>,
    hub_hosts: &[String],
    days: u32,
) -> anyhow::Result<usize> {
    let bundles = dir.join("bundles");
    create_private_dir(&bundles)?;
    let mut written = 0;
    for id in crate::registry::access_table().identities() {
        // Only hubs are dialled, so only their certificates name hosts; the others are told
        // apart by their common name, which the hub's access control reads. A relay (a hub
        // chained to the rig's on a GPU host) is dialled by that host's own services.
        let names: Vec<String> = match id.name {
            access::HUB => {
                let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
                names.extend(hub_hosts.iter().cloned());
                names
            }
            access::RELAY => vec!["localhost".to_owned(), "127.0.0.1".to_owned()],
            _ => Vec::new(),
        };
        let mut params = CertificateParams::new(names.clone())
            .with_context(|| format!("hub host names {names:?}: not DNS names or IP addresses"))?;
        params.distinguished_name.push(DnType::CommonName, access::common_name(id.name, rig));
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        validity(&mut params, days);
        let key = KeyPair::generate().with_context(|| format!("generate the key of {}", id.name))?;
        let cert = params
            .signed_by(&key, &issuer)
            .with_context(|| format!("sign the certificate of {}", id.name))?;
        let (cert, key) = (cert.pem(), key.serialize_pem());
        write(dir, &format!("{}.pem", id.name), &cert, false)?;
        write(dir, &format!("{}.key", id.name), &key, true)?;
        // The folder to copy to the machine that runs this identity: what it needs, no more.
        let bundle = bundles.join(id.name);
        create_private_dir(&bundle)?;
        write(&bundle, "ca.pem", ca_pem, false)?;
        write(&bundle, &format!("{}.pem", id.name), &cert, false)?;
        write(&bundle, &format!("{}.key", id.name), &key, true)?;
        written += 1;
    }
    Ok(written)
}

/// A folder only its owner can enter (0700 when it is made here).
fn create_private_dir(dir: &Path) -> anyhow::Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    if dir.is_dir() {
        return Ok(());
    }
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .with_context(|| format!("create {}", dir.display()))
}

/// Writes a file whole; a secret is created with mode 0600 from the first byte (never
/// readable by others, not even between its creation and a chmod).
fn write(dir: &Path, name: &str, text: &str, secret: bool) -> anyhow::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt;
    let path = dir.join(name);
    // Removed first: an existing file keeps its mode through a truncating open.
    match std::fs::remove_file(&path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("replace {}", path.display())),
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true).mode(if secret { 0o600 } else { 0o644 });
    let mut file = options.open(&path).with_context(|| format!("create {}", path.display()))?;
    file.write_all(text.as_bytes()).with_context(|| format!("write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn keys_are_private_from_their_creation_and_each_identity_has_a_bundle() {
        let dir = tempfile::tempdir().unwrap();
        let tls = dir.path().join("tls");
        let rig = RigId::new("sim0").unwrap();
        init(&tls, &rig, &[], false, 30).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&tls.join("ca.key")), 0o600);
        assert_eq!(mode(&tls), 0o700);
        for id in crate::registry::access_table().identities() {
            assert_eq!(mode(&tls.join(format!("{}.key", id.name))), 0o600, "{}", id.name);
            let bundle = tls.join("bundles").join(id.name);
            let mut files: Vec<String> = std::fs::read_dir(&bundle)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            files.sort();
            let mut want = ["ca.pem".to_owned(), format!("{}.key", id.name), format!("{}.pem", id.name)];
            want.sort();
            assert_eq!(files, want);
            assert_eq!(mode(&bundle.join(format!("{}.key", id.name))), 0o600);
        }
        assert!(!tls.join("bundles/policy/ca.key").exists(), "the CA key stays apart");
        let before = std::fs::read_to_string(tls.join("policy.pem")).unwrap();
        rotate(&tls, &rig, &[], 30).unwrap();
        assert_ne!(std::fs::read_to_string(tls.join("policy.pem")).unwrap(), before, "rotate issues anew");
        assert_eq!(mode(&tls.join("policy.key")), 0o600);
        assert!(init(&tls, &rig, &[], false, 30).is_err(), "init over a CA needs --force");
    }
}
