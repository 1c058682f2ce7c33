//! gRPC clients with the bearer token on every call.

use h2r_proto::MAX_MESSAGE_BYTES;
use h2r_proto::v1::admin_client::AdminClient;
use h2r_proto::v1::worker_client::WorkerClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Status};

use crate::WorkerError;

#[derive(Clone)]
pub struct Auth(Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>);

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

pub type Worker = WorkerClient<InterceptedService<Channel, Auth>>;
pub type Admin = AdminClient<InterceptedService<Channel, Auth>>;

fn auth(t: &Target) -> Result<Auth, WorkerError> {
    let bad = || WorkerError::Target { url: t.url.clone(), what: "the token must be printable ASCII".into() };
    t.token.as_deref().map(|v| format!("Bearer {v}").parse().map_err(|_| bad())).transpose().map(Auth)
}

/// How to reach the coordinator: its URL (`https://` for TLS), the CA certificate (PEM) that
/// signed its certificate, and the bearer token.
#[derive(Clone, Debug, Default)]
pub struct Target {
    pub url: String,
    pub ca: Option<Vec<u8>>,
    pub token: Option<String>,
}

impl Target {
    /// The endpoint this target describes, or what is wrong with it: errors no retry can mend.
    pub fn endpoint(&self) -> Result<Endpoint, WorkerError> {
        let url = &self.url;
        let bad = |what: String| WorkerError::Target { url: url.clone(), what };
        let mut ep = Endpoint::from_shared(url.to_string()).map_err(|e| bad(e.to_string()))?;
        if url.starts_with("https://") {
            let Some(ca) = &self.ca else {
                return Err(bad(
                    "https needs --tls-ca (the CA certificate that signed the coordinator's)".into()
                ));
            };
            let tls = tonic::transport::ClientTlsConfig::new()
                .ca_certificate(tonic::transport::Certificate::from_pem(ca));
            ep = ep.tls_config(tls).map_err(|e| bad(e.to_string()))?;
        } else if !url.starts_with("http://") {
            return Err(bad("expected http://HOST:PORT, https://HOST:PORT or HOST:PORT".into()));
        }
        Ok(ep)
    }

    /// Checks the target without connecting.
    pub fn check(&self) -> Result<(), WorkerError> {
        self.endpoint().map(|_| ())
    }
}

/// A gRPC error's message with its causes, and a hint where they are the sign of a protocol
/// mismatch: a plain `http://` client talking to a TLS coordinator sees only a transport error
/// ("h2 protocol error" underneath).
pub fn explain(s: &Status) -> String {
    let mut m = s.message().to_string();
    let mut cause = std::error::Error::source(s);
    while let Some(c) = cause {
        let c_text = c.to_string();
        if !m.ends_with(&c_text) {
            m = format!("{m}: {c_text}");
        }
        cause = c.source();
    }
    if m.starts_with("transport error") || m.contains("h2 protocol error") {
        m.push_str(" (is the coordinator serving TLS? then use https://HOST:PORT with --tls-ca)");
    }
    m
}

async fn channel(t: &Target) -> Result<Channel, WorkerError> {
    let ep = t.endpoint()?;
    ep.connect_timeout(std::time::Duration::from_secs(5))
        .connect()
        .await
        .map_err(|e| WorkerError::Connect { url: t.url.clone(), what: e.to_string() })
}

pub async fn worker(t: &Target) -> Result<Worker, WorkerError> {
    let c = WorkerClient::with_interceptor(channel(t).await?, auth(t)?);
    Ok(c.max_decoding_message_size(MAX_MESSAGE_BYTES).max_encoding_message_size(MAX_MESSAGE_BYTES))
}

pub async fn admin(t: &Target) -> Result<Admin, WorkerError> {
    let c = AdminClient::with_interceptor(channel(t).await?, auth(t)?);
    Ok(c.max_decoding_message_size(MAX_MESSAGE_BYTES))
}
