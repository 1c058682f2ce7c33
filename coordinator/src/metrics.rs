//! The coordinator's Prometheus metrics: OpenMetrics text for `/metrics` (see `http`).

use std::sync::atomic::AtomicU64;

use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;

use crate::book::Book;

/// The service's own counters, kept across scrapes (the campaign gauges are read from the
/// book at each scrape).
#[derive(Default)]
pub struct Metrics {
    /// Shard bytes accepted.
    pub intake_bytes: Counter,
    /// Units completed.
    pub completions: Counter,
    /// Completions refused as duplicates of a finished unit.
    pub duplicates: Counter,
    /// Units reported failed by workers.
    pub failures: Counter,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct CampaignLabel {
    campaign: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct UnitLabels {
    campaign: String,
    state: &'static str,
}

/// The metrics page: the book's campaigns as they are now, and the service's counters.
async fn page(book: &Book, m: &Metrics) -> Result<String, std::fmt::Error> {
    let status = book.status(None).await.unwrap_or_default();
    let units = Family::<UnitLabels, Gauge>::default();
    let rate = Family::<CampaignLabel, Gauge<f64, AtomicU64>>::default();
    let expiries = Family::<CampaignLabel, Counter>::default();
    for c in &status {
        for (state, n) in [
            ("pending", c.units.pending),
            ("leased", c.units.leased),
            ("done", c.units.done),
            ("parked", c.units.parked),
        ] {
            let n = i64::try_from(n).unwrap_or(i64::MAX);
            units.get_or_create(&UnitLabels { campaign: c.name.clone(), state }).set(n);
        }
        let campaign = CampaignLabel { campaign: c.name.clone() };
        rate.get_or_create(&campaign).set(c.seeds_per_second);
        expiries.get_or_create(&campaign).inc_by(c.lease_expiries);
    }
    let mut r = Registry::with_prefix("h2r");
    r.register("units", "Work units of each campaign by state", units);
    r.register("seeds_per_second", "Seeds completed per second, recent", rate);
    r.register("lease_expiries", "Leases that expired before completion", expiries);
    r.register("intake_bytes", "Shard bytes accepted", m.intake_bytes.clone());
    r.register("completions", "Units completed", m.completions.clone());
    r.register("duplicate_completions", "Completions of an already finished unit", m.duplicates.clone());
    r.register("unit_failures", "Units reported failed by workers", m.failures.clone());
    let mut s = String::new();
    encode(&mut s, &r)?;
    Ok(s)
}

/// The `/metrics` reply.
pub(crate) async fn scrape(book: &Book, m: &Metrics) -> Response {
    match page(book, m).await {
        Ok(body) => (
            StatusCode::OK,
            [(header::CONTENT_TYPE, "application/openmetrics-text; version=1.0.0; charset=utf-8")],
            body,
        )
            .into_response(),
        Err(_) => StatusCode::INTERNAL_SERVER_ERROR.into_response(),
    }
}
