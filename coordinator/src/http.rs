//! The coordinator's HTTP side (`--http`, `--metrics` an alias): a dashboard page, its JSON
//! API under `/api/v1/` and the Prometheus metrics, on one axum server.
//!
//! With a token, `/api/v1/` needs `Authorization: Bearer TOKEN`; the page holds no data and
//! asks for the token itself; `/metrics` stays open (counts only, for scrapers).

use std::sync::Arc;

use axum::Router;
use axum::extract::{Path, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde::Serialize;
use sqlx::Row;
use tokio::net::TcpListener;

use crate::book::{Book, BookError};
use crate::metrics::Metrics;

/// The page, with its script and styles; it fetches everything else from `/api/v1/`.
const DASHBOARD: &str = include_str!("dashboard.html");

#[derive(Clone)]
struct App {
    book: Arc<Book>,
    metrics: Arc<Metrics>,
    token: Option<String>,
}

#[derive(Serialize)]
struct Parked {
    unit: u64,
    seed_start: u64,
    seed_end: u64,
    attempts: u32,
    error: String,
}

#[derive(Serialize)]
struct Campaign {
    name: String,
    state: String,
    seeds: crate::book::Counts,
    units: crate::book::Counts,
    seeds_per_second: f64,
    eta_s: f64,
    lease_expiries: u64,
    parked: Vec<Parked>,
}

#[derive(Serialize)]
struct Campaigns {
    campaigns: Vec<Campaign>,
    /// What the operator should know (a full disk, say).
    warnings: Vec<String>,
}

#[derive(Serialize)]
struct Worker {
    id: String,
    hostname: String,
    threads: i64,
    version: String,
    registered_ms: i64,
    /// When it was last given a unit (unix ms).
    last_lease_ms: Option<i64>,
    units_done: i64,
    /// `busy` (holds a live lease) or `idle`.
    state: &'static str,
    /// The units it holds now, as `campaign/unit`.
    current: Vec<String>,
}

#[derive(serde::Deserialize)]
struct StatsQuery {
    campaign: Option<String>,
}

fn book_error(e: BookError) -> Response {
    let code = match &e {
        BookError::NotFound(_) => StatusCode::NOT_FOUND,
        BookError::Invalid(_) | BookError::Refused(_) => StatusCode::BAD_REQUEST,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    };
    (code, axum::Json(serde_json::json!({ "error": e.to_string() }))).into_response()
}

fn internal(e: impl std::fmt::Display) -> Response {
    (StatusCode::INTERNAL_SERVER_ERROR, axum::Json(serde_json::json!({ "error": e.to_string() })))
        .into_response()
}

async fn campaigns(State(app): State<App>) -> Response {
    let list = match app.book.status(None).await {
        Ok(l) => l,
        Err(e) => return book_error(e),
    };
    let campaigns = list
        .iter()
        .map(|c| Campaign {
            name: c.name.clone(),
            state: c.state.clone(),
            seeds: c.seeds.clone(),
            units: c.units.clone(),
            seeds_per_second: c.seeds_per_second,
            eta_s: c.eta_s,
            lease_expiries: c.lease_expiries,
            parked: c
                .parked
                .iter()
                .map(|p| Parked {
                    unit: p.unit,
                    seed_start: p.seeds.start,
                    seed_end: p.seeds.end,
                    attempts: p.attempts,
                    error: p.error.clone(),
                })
                .collect(),
        })
        .collect();
    axum::Json(Campaigns { campaigns, warnings: app.book.warnings() }).into_response()
}

async fn workers(State(app): State<App>) -> Response {
    let rows = sqlx::query(
        "SELECT w.id, w.hostname, w.threads, w.version, w.registered_ms, MAX(l.issued_ms), \
         COALESCE(SUM(u.state = 'done'), 0) \
         FROM workers w LEFT JOIN leases l ON l.worker = w.id \
         LEFT JOIN units u ON u.campaign_id = l.campaign_id AND u.unit = l.unit AND u.lease_id = l.id \
         GROUP BY w.id ORDER BY w.registered_ms, w.id",
    )
    .fetch_all(app.book.index.pool())
    .await;
    let rows = match rows {
        Ok(r) => r,
        Err(e) => return internal(e),
    };
    // The units held now: live leases, by the worker their row names.
    let ids = app.book.live_leases();
    let mut held = Vec::new();
    for chunk in ids.chunks(h2r_storage::index::MAX_PARAMS) {
        let mut q = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
            "SELECT l.id, l.worker, c.name, l.unit FROM leases l JOIN campaigns c ON c.id = l.campaign_id \
             WHERE l.id IN (",
        );
        let mut s = q.separated(", ");
        for id in chunk {
            s.push_bind(id);
        }
        q.push(")");
        match q.build().fetch_all(app.book.index.pool()).await {
            Ok(r) => held.extend(r),
            Err(e) => return internal(e),
        }
    }
    let mut current: std::collections::HashMap<String, Vec<String>> = Default::default();
    for r in &held {
        let (worker, campaign, unit): (String, String, i64) = (r.get(1), r.get(2), r.get(3));
        current.entry(worker).or_default().push(format!("{campaign}/{unit}"));
    }
    let list: Vec<Worker> = rows
        .iter()
        .map(|r| {
            let id: String = r.get(0);
            let current = current.remove(&id).unwrap_or_default();
            Worker {
                hostname: r.get(1),
                threads: r.get(2),
                version: r.get(3),
                registered_ms: r.get(4),
                last_lease_ms: r.get(5),
                units_done: r.get(6),
                state: if current.is_empty() { "idle" } else { "busy" },
                current,
                id,
            }
        })
        .collect();
    axum::Json(serde_json::json!({ "workers": list })).into_response()
}

/// Seeds done per minute over the last hour, oldest first (60 numbers; the last is the
/// minute under way).
async fn throughput(State(app): State<App>) -> Response {
    let now_min = crate::book::now_ms() / 60_000;
    let rows = sqlx::query(
        "SELECT u.done_ms / 60000, SUM(MIN(c.unit_size, c.seed_end - c.seed_start - u.unit * c.unit_size)) \
         FROM units u JOIN campaigns c ON c.id = u.campaign_id \
         WHERE u.state = 'done' AND u.done_ms >= ? GROUP BY 1",
    )
    .bind((now_min - 59) * 60_000)
    .fetch_all(app.book.index.pool())
    .await;
    let rows = match rows {
        Ok(r) => r,
        Err(e) => return internal(e),
    };
    let mut per_minute = vec![0i64; 60];
    for r in rows {
        let (m, n): (i64, i64) = (r.get(0), r.get(1));
        if let Some(slot) = usize::try_from(m - (now_min - 59)).ok().and_then(|i| per_minute.get_mut(i)) {
            *slot = n;
        }
    }
    axum::Json(serde_json::json!({ "seeds_per_minute": per_minute })).into_response()
}

async fn stats(State(app): State<App>, Query(q): Query<StatsQuery>) -> Response {
    let f = h2r_storage::index::Filter { campaign: q.campaign, ..Default::default() };
    match app.book.index.stats(&f).await {
        Ok(s) => axum::Json(s).into_response(),
        Err(e) => internal(e),
    }
}

async fn retry(State(app): State<App>, Path(name): Path<String>) -> Response {
    match app.book.retry(&name).await {
        Ok(n) => axum::Json(serde_json::json!({ "campaign": name, "requeued": n })).into_response(),
        Err(e) => book_error(e),
    }
}

async fn scrape(State(app): State<App>) -> Response {
    crate::metrics::scrape(&app.book, &app.metrics).await
}

/// `/api/v1/` needs the bearer token when the coordinator has one.
async fn authorised(State(app): State<App>, req: Request, next: Next) -> Response {
    if let Some(t) = &app.token {
        let got = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        if !crate::bearer_matches(t, got) {
            let body = serde_json::json!({ "error": "this coordinator needs `Authorization: Bearer TOKEN` (--token-file)" });
            return (StatusCode::UNAUTHORIZED, axum::Json(body)).into_response();
        }
    }
    next.run(req).await
}

/// Serves the page, the API and `/metrics` on `listener` until the process ends.
pub async fn serve(listener: TcpListener, book: Arc<Book>, metrics: Arc<Metrics>, token: Option<String>) {
    let app = App { book, metrics, token };
    let api = Router::new()
        .route("/campaigns", get(campaigns))
        .route("/campaigns/{name}/retry", post(retry))
        .route("/workers", get(workers))
        .route("/throughput", get(throughput))
        .route("/stats", get(stats))
        .layer(middleware::from_fn_with_state(app.clone(), authorised));
    let router = Router::new()
        .route("/", get(|| async { Html(DASHBOARD) }))
        .route("/metrics", get(scrape))
        .nest("/api/v1", api)
        .with_state(app);
    if let Err(e) = axum::serve(listener, router).await {
        tracing::error!("HTTP server stopped: {e}");
    }
}
