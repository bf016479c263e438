//! The all-reduce transport: a star over TCP through rank 0. Rank 0 listens on `MASTER_PORT`;
//! every other rank connects, says who it is, and for each collective call sends its f32 vector
//! and receives the sum. Rank 0 adds the vectors in rank order (0, 1, …, W − 1), so every rank
//! gets the same bits, and a world of two sums `g₀ + g₁` exactly as one process accumulating
//! micro-batches 0 and 1 does.
//!
//! Why not burn-collective: its global (multi-process) all-reduce in burn 0.21.0 hangs from the
//! second call on. Every global strategy ends with `SyncService::sync`, which waits until the
//! list of synced nodes equals the node set and then clears a copy of that list
//! (`lock().to_vec()` … `clear()`), so the shared list keeps growing and the second call never
//! sees equality (measured: two ranks on 127.0.0.1 finish the first all-reduce and wait forever
//! in the second). `Group` is the seam: the transport can move to burn-collective once fixed.
//!
//! Every socket has `World::timeout` as its read and write timeout, and a peer that stopped
//! closes its socket: both end the call with an error naming the rank, never a hang.

use super::World;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, ToSocketAddrs};
use std::time::Instant;

const MAGIC: &[u8; 4] = b"R2E1";

/// Rank 0 holds a stream per other rank (index r − 1); the others hold one stream to rank 0.
pub struct Star {
    world: World,
    peers: Vec<TcpStream>,
    calls: u64,
}

fn io_err(w: &World, what: &str, e: std::io::Error) -> String {
    let timeout = matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut);
    if timeout {
        format!(
            "rank {} of {}: {what}: no answer within {} s (timeout): a rank stopped or hangs",
            w.rank,
            w.size,
            w.timeout.as_secs()
        )
    } else {
        format!("rank {} of {}: {what}: {e} (a rank stopped?)", w.rank, w.size)
    }
}

fn prepare(s: &TcpStream, w: &World) -> std::io::Result<()> {
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(w.timeout))?;
    s.set_write_timeout(Some(w.timeout))
}

impl Star {
    /// Rendezvous: rank 0 accepts the W − 1 others (any order), the others connect to it,
    /// retrying until the timeout (rank 0 may start later).
    pub fn connect(world: &World) -> Result<Star, String> {
        let w = world.clone();
        let peers = if w.rank == 0 { Self::accept_all(&w)? } else { vec![Self::dial(&w)?] };
        Ok(Star { world: w, peers, calls: 0 })
    }

    fn accept_all(w: &World) -> Result<Vec<TcpStream>, String> {
        let l = TcpListener::bind(("0.0.0.0", w.master_port))
            .map_err(|e| format!("rank 0: listening on port {} (MASTER_PORT): {e}", w.master_port))?;
        l.set_nonblocking(true).map_err(|e| e.to_string())?;
        let mut slots: Vec<Option<TcpStream>> = (1..w.size).map(|_| None).collect();
        let t0 = Instant::now();
        while slots.iter().any(Option::is_none) {
            match l.accept() {
                Ok((s, from)) => {
                    s.set_nonblocking(false).map_err(|e| e.to_string())?;
                    prepare(&s, w).map_err(|e| e.to_string())?;
                    let r = Self::hello_in(&s, w).map_err(|e| format!("rank 0: a connection from {from}: {e}"))?;
                    if slots[r - 1].is_some() {
                        return Err(format!("rank 0: two processes say they are rank {r}"));
                    }
                    slots[r - 1] = Some(s);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if t0.elapsed() > w.timeout {
                        let missing: Vec<usize> = (1..w.size).filter(|r| slots[r - 1].is_none()).collect();
                        return Err(format!(
                            "rank 0 of {}: ranks {missing:?} did not connect to port {} within {} s (timeout)",
                            w.size,
                            w.master_port,
                            w.timeout.as_secs()
                        ));
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                Err(e) => return Err(format!("rank 0: accepting on port {}: {e}", w.master_port)),
            }
        }
        Ok(slots.into_iter().flatten().collect())
    }

    /// Rank 0's side of the greeting: the peer's magic, rank and world size; answers "ok".
    fn hello_in(mut s: &TcpStream, w: &World) -> Result<usize, String> {
        let mut b = [0u8; 12];
        s.read_exact(&mut b).map_err(|e| e.to_string())?;
        let (rank, size) =
            (u32::from_le_bytes(b[4..8].try_into().unwrap()), u32::from_le_bytes(b[8..].try_into().unwrap()));
        if &b[..4] != MAGIC {
            return Err("not an r2e2r rank (another program on MASTER_PORT?)".into());
        }
        if size as usize != w.size || rank == 0 || rank as usize >= w.size {
            return Err(format!("rank {rank} of WORLD_SIZE {size} joined a world of {}", w.size));
        }
        s.write_all(b"ok").map_err(|e| e.to_string())?;
        Ok(rank as usize)
    }

    fn dial(w: &World) -> Result<TcpStream, String> {
        let target = format!("{}:{}", w.master_addr, w.master_port);
        let t0 = Instant::now();
        loop {
            let addrs = target.to_socket_addrs().map_err(|e| format!("rank {}: resolving {target}: {e}", w.rank))?;
            for a in addrs {
                if let Ok(mut s) = TcpStream::connect_timeout(&a, std::time::Duration::from_secs(2)) {
                    prepare(&s, w).map_err(|e| e.to_string())?;
                    let mut hello = MAGIC.to_vec();
                    hello.extend((w.rank as u32).to_le_bytes());
                    hello.extend((w.size as u32).to_le_bytes());
                    s.write_all(&hello).map_err(|e| io_err(w, "greeting rank 0", e))?;
                    let mut ok = [0u8; 2];
                    s.read_exact(&mut ok).map_err(|e| io_err(w, "rank 0 refused this rank", e))?;
                    return Ok(s);
                }
            }
            if t0.elapsed() > w.timeout {
                return Err(format!(
                    "rank {} of {}: rank 0 at {target} (MASTER_ADDR:MASTER_PORT) did not answer within {} s (timeout)",
                    w.rank,
                    w.size,
                    w.timeout.as_secs()
                ));
            }
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    }

    /// The element-wise sum over the ranks of `v` (the same length on every rank).
    pub fn sum(&mut self, v: &[f32], what: &str) -> Result<Vec<f32>, String> {
        self.calls += 1;
        let w = self.world.clone();
        let header = |n: usize, call: u64| [call.to_le_bytes(), (n as u64).to_le_bytes()].concat();
        if w.rank != 0 {
            let s = &mut self.peers[0];
            s.write_all(&header(v.len(), self.calls)).map_err(|e| io_err(&w, what, e))?;
            write_f32(s, v).map_err(|e| io_err(&w, what, e))?;
            let mut out = vec![0f32; v.len()];
            read_f32(s, &mut out).map_err(|e| io_err(&w, &format!("{what} (rank 0, the hub)"), e))?;
            return Ok(out);
        }
        let mut acc = v.to_vec();
        let mut buf = vec![0f32; v.len()];
        for (i, s) in self.peers.iter_mut().enumerate() {
            let peer = format!("{what} (from rank {})", i + 1);
            let mut h = [0u8; 16];
            s.read_exact(&mut h).map_err(|e| io_err(&w, &peer, e))?;
            let (call, n) =
                (u64::from_le_bytes(h[..8].try_into().unwrap()), u64::from_le_bytes(h[8..].try_into().unwrap()));
            if call != self.calls || n as usize != v.len() {
                return Err(format!(
                    "rank 0: {peer}: call {call} of {n} values, expected call {} of {} (the ranks run different steps \
                     or configs)",
                    self.calls,
                    v.len()
                ));
            }
            read_f32(s, &mut buf).map_err(|e| io_err(&w, &peer, e))?;
            for (a, b) in acc.iter_mut().zip(&buf) {
                *a += *b;
            }
        }
        for (i, s) in self.peers.iter_mut().enumerate() {
            write_f32(s, &acc).map_err(|e| io_err(&w, &format!("{what} (to rank {})", i + 1), e))?;
        }
        Ok(acc)
    }
}

const CHUNK: usize = 1 << 16;

fn write_f32(s: &mut TcpStream, v: &[f32]) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(4 * CHUNK.min(v.len()));
    for c in v.chunks(CHUNK) {
        bytes.clear();
        c.iter().for_each(|x| bytes.extend_from_slice(&x.to_le_bytes()));
        s.write_all(&bytes)?;
    }
    Ok(())
}

fn read_f32(s: &mut TcpStream, out: &mut [f32]) -> std::io::Result<()> {
    let mut bytes = vec![0u8; 4 * CHUNK.min(out.len())];
    for c in out.chunks_mut(CHUNK) {
        let b = &mut bytes[..4 * c.len()];
        s.read_exact(b)?;
        for (x, q) in c.iter_mut().zip(b.chunks_exact(4)) {
            *x = f32::from_le_bytes(q.try_into().unwrap());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_ranks_in_threads_sum_in_rank_order_and_a_vanished_rank_is_an_error() {
        let port = {
            let l = TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let world = move |rank| World {
            size: 3,
            rank,
            master_port: port,
            timeout: std::time::Duration::from_secs(20),
            ..World::single()
        };
        let hs: Vec<_> = (0..3)
            .map(|r| {
                std::thread::spawn(move || {
                    let mut s = Star::connect(&world(r)).unwrap();
                    let a = s.sum(&[r as f32, 1.0, 0.1 * r as f32], "first").unwrap();
                    let b = s.sum(&vec![1.0; 200_000], "second").unwrap();
                    if r == 2 {
                        return (a, b[0], None);
                    }
                    // Rank 2 has gone: the next call fails with an error, not a hang.
                    (a, b[0], Some(s.sum(&[1.0], "third").unwrap_err()))
                })
            })
            .collect();
        for h in hs {
            let (a, b, err) = h.join().unwrap();
            assert_eq!(a, vec![3.0, 3.0, 0.0 + 0.1 + 0.2]);
            assert_eq!(b, 3.0);
            if let Some(e) = err {
                assert!(e.contains("third"), "{e}");
            }
        }
    }
}
