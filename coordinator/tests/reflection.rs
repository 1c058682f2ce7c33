//! gRPC server reflection answers in both versions that clients speak: `v1` (grpcurl) and
//! `v1alpha` (grpcio-reflection, and many other tools).

use std::time::Duration;

use tokio_stream::StreamExt;

async fn serve() -> (String, tokio::sync::oneshot::Sender<()>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let config = h2r_coordinator::Config {
        data: dir.path().join("data"),
        token: None,
        lease: Duration::from_secs(60),
        http: None,
        tls: None,
        store: None,
        reclaim_leases: false,
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(h2r_coordinator::serve(config, listener, async {
        let _ = stopped.await;
    }));
    (url, stop, dir)
}

async fn channel(url: &str) -> tonic::transport::Channel {
    let ep = tonic::transport::Endpoint::from_shared(url.to_string()).unwrap();
    for _ in 0..100 {
        if let Ok(c) = ep.connect().await {
            return c;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("the coordinator did not come up at {url}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services_in_v1_and_v1alpha() {
    let (url, _stop, _dir) = serve().await;
    let ch = channel(&url).await;
    let want = ["h2r.v1.Admin", "h2r.v1.Worker", "grpc.health.v1.Health"];

    use tonic_reflection::pb::v1;
    let mut c = v1::server_reflection_client::ServerReflectionClient::new(ch.clone());
    let req = v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(String::new())),
    };
    let mut replies = c.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(l)) =
        replies.next().await.unwrap().unwrap().message_response
    else {
        panic!("v1: not a service list")
    };
    let names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
    for w in want {
        assert!(names.iter().any(|n| n == w), "v1 lists {names:?}");
    }

    use tonic_reflection::pb::v1alpha;
    let mut c = v1alpha::server_reflection_client::ServerReflectionClient::new(ch);
    let req = v1alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            v1alpha::server_reflection_request::MessageRequest::ListServices(String::new()),
        ),
    };
    let mut replies = c.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let Some(v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(l)) =
        replies.next().await.unwrap().unwrap().message_response
    else {
        panic!("v1alpha: not a service list")
    };
    let names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
    for w in want {
        assert!(names.iter().any(|n| n == w), "v1alpha lists {names:?}");
    }
}
