//! Prometheus text exposition on a plain TCP listener (one small page; no HTTP framework).

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

use crate::book::Book;
use crate::service::Metrics;

async fn page(book: &Book, m: &Metrics) -> String {
    let mut s = String::new();
    let status = book.status(None).await.unwrap_or_default();
    let _ = writeln!(s, "# TYPE h2r_units gauge");
    for c in &status {
        for (state, n) in [
            ("pending", c.units.pending),
            ("leased", c.units.leased),
            ("done", c.units.done),
            ("parked", c.units.parked),
        ] {
            let _ = writeln!(s, "h2r_units{{campaign=\"{}\",state=\"{state}\"}} {n}", c.name);
        }
    }
    let _ = writeln!(s, "# TYPE h2r_seeds_per_second gauge");
    for c in &status {
        let _ = writeln!(s, "h2r_seeds_per_second{{campaign=\"{}\"}} {}", c.name, c.seeds_per_second);
    }
    let _ = writeln!(s, "# TYPE h2r_lease_expiries_total counter");
    for c in &status {
        let _ = writeln!(s, "h2r_lease_expiries_total{{campaign=\"{}\"}} {}", c.name, c.lease_expiries);
    }
    for (name, v) in [
        ("h2r_intake_bytes_total", &m.intake_bytes),
        ("h2r_completions_total", &m.completions),
        ("h2r_duplicate_completions_total", &m.duplicates),
        ("h2r_unit_failures_total", &m.failures),
    ] {
        let _ = writeln!(s, "# TYPE {name} counter\n{name} {}", v.load(Ordering::Relaxed));
    }
    s
}

pub async fn serve(listener: TcpListener, book: Arc<Book>, m: Arc<Metrics>) {
    loop {
        let Ok((mut sock, _)) = listener.accept().await else { continue };
        let book = book.clone();
        let m = m.clone();
        tokio::spawn(async move {
            let mut buf = [0u8; 1024];
            let _ = sock.read(&mut buf).await;
            let body = page(&book, &m).await;
            let head = format!(
                "HTTP/1.1 200 OK\r\ncontent-type: text/plain; version=0.0.4\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                body.len()
            );
            let _ = sock.write_all(head.as_bytes()).await;
            let _ = sock.write_all(body.as_bytes()).await;
        });
    }
}
