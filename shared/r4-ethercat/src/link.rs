//! Runs ethercrab's futures on the calling thread: polls the future, sends the frames it
//! queued through our raw socket, hands back the frames that return, until it is done. One
//! thread, no executor, no hand-off: what a 10 kHz control thread needs.

use std::future::Future;
use std::pin::pin;
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};

use ethercrab::{PduRx, PduTx};

use crate::socket::RawSocket;

/// The longest a wait for one returning frame lasts before the future is polled again (its
/// own timers — PDU timeout, state-transition timeout, wait-loop delays — decide the rest).
const RECV_SLICE: Duration = Duration::from_micros(200);

/// How long a wait for a returning frame polls before it blocks (chosen: a process-data round
/// trip on a veth to the emulator takes 20-60 µs; a blocking wake-up costs about as much).
const SPIN: Duration = Duration::from_micros(150);

/// Largest Ethernet frame handled (standard MTU plus header).
pub const FRAME_BUF: usize = 1536;

pub struct Link {
    pub sock: RawSocket,
    pub tx: PduTx<'static>,
    pub rx: PduRx<'static>,
    buf: Box<[u8; FRAME_BUF]>,
    /// Frames that came back but were not ours or could not be parsed.
    pub foreign_frames: u64,
}

impl Link {
    pub fn new(sock: RawSocket, tx: PduTx<'static>, rx: PduRx<'static>) -> Link {
        Link {
            sock,
            tx,
            rx,
            buf: Box::new([0; FRAME_BUF]),
            foreign_frames: 0,
        }
    }

    /// Drives `fut` to completion; `None` if `deadline` passes first (the future is dropped;
    /// ethercrab releases its frames).
    pub fn run<F: Future>(&mut self, fut: F, deadline: Instant) -> Option<F::Output> {
        let mut fut = pin!(fut);
        let mut cx = Context::from_waker(Waker::noop());
        loop {
            if let Poll::Ready(v) = fut.as_mut().poll(&mut cx) {
                return Some(v);
            }
            self.send_queued();
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            self.receive_one((now + RECV_SLICE).min(deadline));
        }
    }

    fn send_queued(&mut self) {
        let Link { sock, tx, .. } = self;
        while let Some(frame) = tx.next_sendable_frame() {
            // A failed send leaves the PDU unanswered: its own timeout reports it.
            let _ = frame.send_blocking(|data| {
                sock.send(data)
                    .map_err(|_| ethercrab::error::Error::SendFrame)
            });
        }
    }

    fn receive_one(&mut self, until: Instant) {
        let Link {
            sock,
            rx,
            buf,
            foreign_frames,
            ..
        } = self;
        let spin = (Instant::now() + SPIN).min(until);
        if let Ok(Some(n)) = sock.recv_spinning(&mut buf[..], until, spin) {
            match rx.receive_frame(&buf[..n]) {
                Ok(ethercrab::ReceiveAction::Processed) => {}
                _ => *foreign_frames += 1,
            }
        }
    }
}
