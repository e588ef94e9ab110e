//! What a run measured, as JSON and as Markdown.

use std::collections::BTreeMap;

use serde::Serialize;

/// One finished request.
pub struct Record {
    /// Seconds from the start of the run to the request's start.
    pub started_s: f64,
    pub latency_s: f64,
    pub status: String,
    pub accepted: bool,
    /// Only for accepted answers: the largest deviation, or what was wrong.
    pub check: Option<Result<f64, String>>,
    /// Retry-After of a refusal, seconds (HTTP 429).
    pub retry_after_s: Option<f64>,
}

#[derive(Serialize, Default, Clone, Copy)]
pub struct Latency {
    pub count: usize,
    pub p50_s: f64,
    pub p90_s: f64,
    pub p99_s: f64,
    pub max_s: f64,
}

impl Latency {
    pub fn of(mut values: Vec<f64>) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        values.sort_by(f64::total_cmp);
        let at = |p: f64| values[((values.len() - 1) as f64 * p).round() as usize];
        Self {
            count: values.len(),
            p50_s: at(0.5),
            p90_s: at(0.9),
            p99_s: at(0.99),
            max_s: *values.last().expect("not empty"),
        }
    }
}

#[derive(Serialize)]
pub struct Report {
    pub scenario: String,
    pub protocol: String,
    pub target: String,
    pub points_per_request: usize,
    pub concurrency: usize,
    pub wall_s: f64,
    pub requests: usize,
    pub accepted: usize,
    pub statuses: BTreeMap<String, usize>,
    pub accepted_per_s: f64,
    pub points_per_s: f64,
    pub latency_accepted: Latency,
    pub latency_rejected: Latency,
    /// The Retry-After values the refusals carried.
    pub retry_after: Latency,
    /// Accepted answers that failed a check (count, order, attributes, positions).
    pub wrong_answers: usize,
    pub first_wrong: Vec<String>,
    /// Largest position deviation from the reference answer, relative to the radius.
    pub max_deviation: f64,
    pub tolerance: f64,
    /// Scenario-specific figures (soak samples, stream frames, failover window).
    pub extra: serde_json::Value,
}

impl Report {
    pub fn new(
        scenario: &str,
        protocol: &str,
        target: &str,
        points: usize,
        concurrency: usize,
        wall_s: f64,
        records: &[Record],
        tolerance: f64,
    ) -> Self {
        let mut statuses = BTreeMap::new();
        for r in records {
            *statuses.entry(r.status.clone()).or_insert(0) += 1;
        }
        let accepted: Vec<&Record> = records.iter().filter(|r| r.accepted).collect();
        let wrong: Vec<String> = accepted
            .iter()
            .filter_map(|r| match &r.check {
                Some(Err(e)) => Some(e.clone()),
                _ => None,
            })
            .collect();
        let max_deviation = accepted
            .iter()
            .filter_map(|r| r.check.as_ref().and_then(|c| c.as_ref().ok()).copied())
            .fold(0.0, f64::max);
        let wall = wall_s.max(1e-9);
        Self {
            scenario: scenario.into(),
            protocol: protocol.into(),
            target: target.into(),
            points_per_request: points,
            concurrency,
            wall_s,
            requests: records.len(),
            accepted: accepted.len(),
            statuses,
            accepted_per_s: accepted.len() as f64 / wall,
            points_per_s: (accepted.len() * points) as f64 / wall,
            latency_accepted: Latency::of(accepted.iter().map(|r| r.latency_s).collect()),
            latency_rejected: Latency::of(
                records
                    .iter()
                    .filter(|r| !r.accepted)
                    .map(|r| r.latency_s)
                    .collect(),
            ),
            retry_after: Latency::of(records.iter().filter_map(|r| r.retry_after_s).collect()),
            wrong_answers: wrong.len(),
            first_wrong: wrong.into_iter().take(5).collect(),
            max_deviation,
            tolerance,
            extra: serde_json::Value::Null,
        }
    }

    pub fn markdown(&self) -> String {
        let l = &self.latency_accepted;
        let r = &self.latency_rejected;
        let statuses: Vec<String> = self
            .statuses
            .iter()
            .map(|(k, v)| format!("{k}: {v}"))
            .collect();
        let mut out = format!(
            "## {} over {} ({})\n\n\
             | figure | value |\n|---|---|\n\
             | points per request | {} |\n| concurrency | {} |\n| wall | {:.1} s |\n\
             | requests | {} ({} accepted) |\n| statuses | {} |\n\
             | accepted throughput | {:.2} req/s, {:.0} points/s |\n\
             | latency of accepted p50 / p90 / p99 / max | {:.3} / {:.3} / {:.3} / {:.3} s |\n\
             | time to reject p50 / p99 ({} rejected) | {:.3} / {:.3} s |\n\
             | Retry-After p50 / max | {} |\n\
             | wrong answers | {} |\n\
             | largest deviation from the reference | {:.2e} of the radius (tolerance {:.1e}) |\n",
            self.scenario,
            self.protocol,
            self.target,
            self.points_per_request,
            self.concurrency,
            self.wall_s,
            self.requests,
            self.accepted,
            statuses.join(", "),
            self.accepted_per_s,
            self.points_per_s,
            l.p50_s,
            l.p90_s,
            l.p99_s,
            l.max_s,
            r.count,
            r.p50_s,
            r.p99_s,
            if self.retry_after.count == 0 {
                "none".to_string()
            } else {
                format!(
                    "{:.1} / {:.1} s",
                    self.retry_after.p50_s, self.retry_after.max_s
                )
            },
            self.wrong_answers,
            self.max_deviation,
            self.tolerance,
        );
        for w in &self.first_wrong {
            out.push_str(&format!("\nwrong: {w}\n"));
        }
        if !self.extra.is_null() {
            out.push_str(&format!(
                "\n```json\n{}\n```\n",
                serde_json::to_string_pretty(&self.extra).unwrap_or_default()
            ));
        }
        out
    }
}
