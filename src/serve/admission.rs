//! Admission: at most `capacity` sessions stream at once, none start while the server drains, and at most
//! `max_connections` connections (sessions, refusals being answered, HTTP requests) hold a thread.
//!
//! Overflow policy: a session beyond capacity is refused with an `error` message and close 1013 (try again
//! later); a connection beyond `max_connections` gets `503` and is closed by the accept loop itself.

use super::protocol::ProtocolError;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

#[derive(Debug)]
pub struct Admission {
    capacity: usize,
    max_connections: usize,
    sessions: AtomicUsize,
    connections: AtomicUsize,
    draining: AtomicBool,
}

/// A streaming session's place; dropping it frees the place.
#[derive(Debug)]
pub struct SessionPermit(Arc<Admission>);

/// A connection's thread; dropping it frees the slot.
#[derive(Debug)]
pub struct ConnectionPermit(Arc<Admission>);

impl Admission {
    pub fn new(capacity: usize, max_connections: usize) -> Arc<Admission> {
        Arc::new(Admission {
            capacity: capacity.max(1),
            max_connections: max_connections.max(1),
            sessions: AtomicUsize::new(0),
            connections: AtomicUsize::new(0),
            draining: AtomicBool::new(false),
        })
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn sessions(&self) -> usize {
        self.sessions.load(Ordering::SeqCst)
    }

    pub fn draining(&self) -> bool {
        self.draining.load(Ordering::SeqCst)
    }

    /// From now on no session starts (SIGTERM).
    pub fn start_draining(&self) {
        self.draining.store(true, Ordering::SeqCst);
    }

    /// True when a new session would be admitted now (`/readyz`).
    pub fn ready(&self) -> bool {
        !self.draining() && self.sessions() < self.capacity
    }

    /// A place for a session, or why not.
    pub fn admit(self: &Arc<Self>) -> Result<SessionPermit, ProtocolError> {
        if self.draining() {
            return Err(ProtocolError::Draining);
        }
        self.sessions
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < self.capacity).then_some(n + 1)
            })
            .map_err(|_| ProtocolError::Capacity(self.capacity))?;
        Ok(SessionPermit(self.clone()))
    }

    /// A thread slot for a new connection, or None beyond `max_connections`.
    pub fn connect(self: &Arc<Self>) -> Option<ConnectionPermit> {
        self.connections
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < self.max_connections).then_some(n + 1)
            })
            .ok()
            .map(|_| ConnectionPermit(self.clone()))
    }
}

impl Drop for SessionPermit {
    fn drop(&mut self) {
        self.0.sessions.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Drop for ConnectionPermit {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capacity_and_draining_refuse_and_permits_free_their_place() {
        let a = Admission::new(2, 3);
        let p1 = a.admit().unwrap();
        let _p2 = a.admit().unwrap();
        assert!(!a.ready());
        assert_eq!(a.admit().unwrap_err(), ProtocolError::Capacity(2));
        drop(p1);
        assert!(a.ready());
        let _p3 = a.admit().unwrap();
        a.start_draining();
        drop(_p3);
        assert_eq!(a.admit().unwrap_err(), ProtocolError::Draining);
        assert!(!a.ready());
        let c: Vec<_> = (0..3).map(|_| a.connect().unwrap()).collect();
        assert!(a.connect().is_none());
        drop(c);
        assert!(a.connect().is_some());
    }
}
