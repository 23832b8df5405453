//! `talus serve`: the dashboard over HTTP with tiny_http, one request at a time (pages are small and
//! a plot renders in milliseconds). Bound to 127.0.0.1 unless told otherwise; read-only; stops when
//! the flag is raised (Ctrl-C), checking it every 200 ms.

use crate::dashboard::Dashboard;
use anyhow::{Result, anyhow};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use talus_data::InputError;

/// Serves `dash` on `bind` (`127.0.0.1:8080`; port 0 picks a free one) until `stop`; `ready` hears the
/// address actually bound before the first request is taken.
pub fn serve(dash: &Dashboard, bind: &str, stop: &AtomicBool, ready: impl FnOnce(SocketAddr)) -> Result<()> {
    let addr: SocketAddr = bind
        .parse()
        .map_err(|_| InputError(format!("--bind {bind:?}: give an address and port, e.g. 127.0.0.1:8080")))?;
    let server = tiny_http::Server::http(addr).map_err(|e| anyhow!("cannot listen on {addr}: {e}"))?;
    let bound = server.server_addr().to_ip().ok_or_else(|| anyhow!("{addr}: not an IP listener"))?;
    ready(bound);
    while !stop.load(Ordering::Relaxed) {
        let rq = match server.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(rq)) => rq,
            Ok(None) => continue,
            Err(e) => {
                eprintln!("talus serve: {e}; still serving");
                continue;
            }
        };
        let method = rq.method().as_str().to_string();
        let reply = dash.respond(&method, rq.url());
        let mut headers = vec![
            header("Content-Type", reply.content_type),
            header("Cache-Control", "no-store"),
            header("X-Content-Type-Options", "nosniff"),
        ];
        if reply.status == 405 {
            headers.push(header("Allow", "GET, HEAD"));
        }
        if let Some(name) = &reply.download {
            headers.push(header("Content-Disposition", &format!("attachment; filename=\"{name}\"")));
        }
        let len = reply.body.len();
        let body = if method == "HEAD" { Vec::new() } else { reply.body };
        let resp = tiny_http::Response::new(
            tiny_http::StatusCode(reply.status),
            headers.into_iter().flatten().collect(),
            std::io::Cursor::new(body),
            Some(len),
            None,
        )
        // Whole answers with a Content-Length, never chunked: every client reads them.
        .with_chunked_threshold(len.saturating_add(1));
        // A browser that went away mid-answer is not the server's failure.
        let _ = rq.respond(resp);
    }
    Ok(())
}

fn header(name: &str, value: &str) -> Option<tiny_http::Header> {
    tiny_http::Header::from_bytes(name.as_bytes(), value.as_bytes()).ok()
}
