//! gRPC clients with the bearer token on every call.

use h2r_proto::MAX_MESSAGE_BYTES;
use h2r_proto::v1::admin_client::AdminClient;
use h2r_proto::v1::worker_client::WorkerClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Status};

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

fn auth(token: Option<&str>) -> Result<Auth, String> {
    token
        .map(|t| format!("Bearer {t}").parse().map_err(|_| "the token must be printable ASCII".to_string()))
        .transpose()
        .map(Auth)
}

async fn channel(url: &str) -> Result<Channel, String> {
    let ep = Endpoint::from_shared(url.to_string()).map_err(|e| format!("--coordinator {url}: {e}"))?;
    ep.connect_timeout(std::time::Duration::from_secs(5))
        .connect()
        .await
        .map_err(|e| format!("--coordinator {url}: cannot connect: {e}"))
}

pub async fn worker(url: &str, token: Option<&str>) -> Result<Worker, String> {
    let c = WorkerClient::with_interceptor(channel(url).await?, auth(token)?);
    Ok(c.max_decoding_message_size(MAX_MESSAGE_BYTES).max_encoding_message_size(MAX_MESSAGE_BYTES))
}

pub async fn admin(url: &str, token: Option<&str>) -> Result<Admin, String> {
    Ok(AdminClient::with_interceptor(channel(url).await?, auth(token)?))
}
