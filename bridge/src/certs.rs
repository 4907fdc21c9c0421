//! `bridge certs --out DIR --hosts a,b,…`: a run's certificate authority and one certificate
//! per host, for mutual TLS between the bridges.
//!
//! In `DIR` (created if missing), every file mode 0600:
//!
//! | file | what |
//! |---|---|
//! | `ca.pem` | the run's CA certificate: every bridge of the run trusts it and nothing else |
//! | `ca-key.pem` | the CA's private key: keep it off the hosts; with it `bridge certs` signs more hosts later |
//! | `<host>.pem`, `<host>-key.pem` | a host's certificate (signed by the CA) and its private key |
//!
//! Each host certificate names its host (subject CN and subject alternative name: a DNS name,
//! or an IP address if the name is one) and serves both ends of a link (server and client
//! authentication), so a host may listen or connect. The learner's host must be named as the
//! actor hosts reach it (`tls/learner.lan:7447` or `quic/learner.lan:7447` needs
//! `learner.lan`); an actor host's certificate is checked for its CA only. Keys are ECDSA
//! P-256; certificates are valid from a day ago for `--days` (365).
//!
//! A `DIR` that already holds `ca.pem` and `ca-key.pem` keeps its CA: the new hosts are signed
//! by it (a host added to a running run). An existing host file is never overwritten.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use protocol::exit::BadInput;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};

/// The CA certificate's file name in a certificates folder (also where a bridge looks for the
/// run's CA beside its own certificate when `--tls-root-ca` is not given).
pub const CA_FILE: &str = "ca.pem";
pub const CA_KEY_FILE: &str = "ca-key.pem";

/// What [`make`] wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Made {
    pub ca: PathBuf,
    /// Whether the CA was made now (false: an existing one signed the hosts).
    pub ca_new: bool,
    pub hosts: Vec<HostFiles>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct HostFiles {
    pub host: String,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
}

/// A host entry: a DNS name (letters, digits, `-`, `_`, `.`) or an IP address.
pub fn check_host(host: &str) -> anyhow::Result<()> {
    let ok = host.parse::<std::net::IpAddr>().is_ok()
        || (!host.is_empty()
            && host.len() <= 253
            && !host.starts_with(['.', '-'])
            && host.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.')));
    anyhow::ensure!(
        ok,
        BadInput::new(format!("--hosts: {host:?} is not a host name (letters, digits, '-', '_', '.') or an IP address"))
    );
    Ok(())
}

fn validity(params: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(i64::from(days));
}

/// Makes (or reuses) the CA in `dir` and a certificate for each of `hosts`.
pub fn make(dir: &Path, hosts: &[String], days: u32) -> anyhow::Result<Made> {
    anyhow::ensure!(!hosts.is_empty(), BadInput::new("--hosts: give at least one host"));
    anyhow::ensure!(days >= 1, BadInput::new("--days must be at least 1"));
    let mut seen = std::collections::BTreeSet::new();
    for h in hosts {
        check_host(h)?;
        anyhow::ensure!(seen.insert(h), BadInput::new(format!("--hosts: {h:?} is given twice")));
        anyhow::ensure!(
            h != "ca" && h != "ca-key",
            BadInput::new(format!("--hosts: {h:?} would overwrite the CA's files"))
        );
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| BadInput::new(format!("{}: cannot create the folder: {e}", dir.display())))?;
    let files: Vec<HostFiles> = hosts
        .iter()
        .map(|h| HostFiles {
            host: h.clone(),
            certificate: dir.join(format!("{h}.pem")),
            private_key: dir.join(format!("{h}-key.pem")),
        })
        .collect();
    for f in &files {
        for p in [&f.certificate, &f.private_key] {
            anyhow::ensure!(
                !p.exists(),
                BadInput::new(format!("{}: exists already (a host's files are never overwritten)", p.display()))
            );
        }
    }

    let ca_path = dir.join(CA_FILE);
    let ca_key_path = dir.join(CA_KEY_FILE);
    let (issuer, ca_new) = match (ca_path.exists(), ca_key_path.exists()) {
        (true, true) => {
            let read = |p: &Path| {
                std::fs::read_to_string(p).map_err(|e| BadInput::new(format!("{}: cannot read: {e}", p.display())))
            };
            let key = KeyPair::from_pem(&read(&ca_key_path)?)
                .map_err(|e| BadInput::new(format!("{}: not a private key: {e}", ca_key_path.display())))?;
            let issuer = Issuer::from_ca_cert_pem(&read(&ca_path)?, key)
                .map_err(|e| BadInput::new(format!("{}: not a CA certificate: {e}", ca_path.display())))?;
            (issuer, false)
        }
        (false, false) => {
            let mut params = CertificateParams::new(Vec::<String>::new())?;
            params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
            let dir_name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            params.distinguished_name.push(DnType::CommonName, format!("ACR run CA {dir_name}").trim_end().to_string());
            params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
            validity(&mut params, days);
            let key = KeyPair::generate()?;
            let cert = params.self_signed(&key)?;
            write_private(&ca_key_path, key.serialize_pem().as_bytes())?;
            write_private(&ca_path, cert.pem().as_bytes())?;
            (Issuer::new(params, key), true)
        }
        (true, false) | (false, true) => anyhow::bail!(BadInput::new(format!(
            "{}: holds one of {CA_FILE} and {CA_KEY_FILE} but not the other; give an empty folder or both",
            dir.display()
        ))),
    };

    for f in &files {
        let mut params = CertificateParams::new(vec![f.host.clone()])
            .map_err(|e| BadInput::new(format!("--hosts: {:?}: {e}", f.host)))?;
        params.distinguished_name.push(DnType::CommonName, f.host.clone());
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        validity(&mut params, days);
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        write_private(&f.private_key, key.serialize_pem().as_bytes())?;
        write_private(&f.certificate, cert.pem().as_bytes())?;
    }
    Ok(Made { ca: ca_path, ca_new, hosts: files })
}

/// Writes a new file readable by its owner only (0600), refusing to replace one.
fn write_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("{}: cannot create", path.display()))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).with_context(|| format!("{}: cannot write", path.display()))
}

/// Checks that `path` holds at least one PEM certificate (bad input otherwise).
pub fn check_certificate_file(path: &Path, what: &str) -> anyhow::Result<()> {
    use rustls_pki_types::CertificateDer;
    use rustls_pki_types::pem::PemObject;
    let certs: Result<Vec<_>, _> = CertificateDer::pem_file_iter(path)
        .map_err(|e| BadInput::new(format!("{what} {}: {e}", path.display())))?
        .collect();
    let certs = certs.map_err(|e| BadInput::new(format!("{what} {}: not a PEM certificate: {e}", path.display())))?;
    anyhow::ensure!(!certs.is_empty(), BadInput::new(format!("{what} {}: no PEM certificate in it", path.display())));
    Ok(())
}

/// Checks that `path` holds a PEM private key (bad input otherwise).
pub fn check_private_key_file(path: &Path, what: &str) -> anyhow::Result<()> {
    use rustls_pki_types::PrivateKeyDer;
    use rustls_pki_types::pem::PemObject;
    PrivateKeyDer::from_pem_file(path)
        .map(|_| ())
        .map_err(|e| BadInput::new(format!("{what} {}: not a PEM private key: {e}", path.display())).into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("acr-certs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_ca_and_host_files_are_made_0600_and_a_kept_ca_signs_more_hosts() {
        let dir = scratch("make");
        let made = make(&dir, &["localhost".into(), "b1".into()], 30).unwrap();
        assert!(made.ca_new);
        for name in ["ca.pem", "ca-key.pem", "localhost.pem", "localhost-key.pem", "b1.pem", "b1-key.pem"] {
            let meta = std::fs::metadata(dir.join(name)).unwrap();
            assert_eq!(meta.permissions().mode() & 0o777, 0o600, "{name}");
        }
        check_certificate_file(&dir.join("b1.pem"), "cert").unwrap();
        check_private_key_file(&dir.join("b1-key.pem"), "key").unwrap();
        let ca = std::fs::read(dir.join("ca.pem")).unwrap();
        // A host added later is signed by the same CA, which is left as it was.
        let more = make(&dir, &["b2".into()], 30).unwrap();
        assert!(!more.ca_new);
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        // Nothing is overwritten, and bad names are refused as bad input.
        let again = make(&dir, &["b1".into()], 30).unwrap_err();
        assert!(again.downcast_ref::<BadInput>().is_some() && again.to_string().contains("exists already"), "{again}");
        assert!(make(&dir, &["Bad Name".into()], 30).unwrap_err().downcast_ref::<BadInput>().is_some());
        assert!(check_certificate_file(&dir.join("b1-key.pem"), "cert").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
