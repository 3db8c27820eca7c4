//! Seeded random streams that belong to one thread.
//!
//! tch draws from torch's global generators, which every thread of a process shares: a
//! draw on one thread moves a stream another thread has just reseeded. The numbers a
//! training step or an evaluation batch draws (latents, synthesis noise, ray jitter)
//! must follow from its seed alone, so they come from [`rand`] and [`randn`], which draw
//! from the stream [`with_stream`] sets on the calling thread: a generator of its own
//! (`csrc/random_stream.cpp`), one per device, made on the first draw there.
//!
//! Invariant: a stream seeded with s draws exactly what torch's global generator draws
//! after `manual_seed(s)`. Outside [`with_stream`] the draws are the global generator's.
//!
//! Weight initialisation is the one thing left on the global generator (tch's
//! initialisers offer no other); [`with_global_seed`] runs it under one process-wide
//! lock, so two initialisations never interleave.

use std::cell::RefCell;
use std::ffi::{c_char, c_int, c_void, CStr};
use std::sync::Mutex;
use tch::{Device, Kind, Tensor};
use torch_sys::C_tensor;

extern "C" {
    fn avatargen_stream_new(
        like: *mut C_tensor,
        seed: u64,
        error: *mut c_char,
        capacity: usize,
    ) -> *mut c_void;
    fn avatargen_stream_free(stream: *mut c_void);
    fn avatargen_stream_fill(
        stream: *mut c_void,
        tensor: *mut C_tensor,
        normal: c_int,
        error: *mut c_char,
        capacity: usize,
    ) -> c_int;
}

const ERROR_CAPACITY: usize = 512;

/// One device's generator of a stream, resolved on the stream's first draw there.
struct DeviceStream {
    device: Device,
    /// Null where the shim cannot copy the device's generator (not CPU or CUDA): the
    /// draws there come from the device's global generator, reseeded with the stream's
    /// seed when this entry was made. Same numbers, no isolation: another thread's or a
    /// nested stream's draws move it.
    raw: *mut c_void,
}

impl Drop for DeviceStream {
    fn drop(&mut self) {
        if !self.raw.is_null() {
            // SAFETY: `raw` came from avatargen_stream_new and is freed once, here.
            unsafe { avatargen_stream_free(self.raw) }
        }
    }
}

struct Stream {
    seed: u64,
    devices: Vec<DeviceStream>,
}

impl Stream {
    /// The stream's generator on `device`, made (or found missing) once per stream.
    fn generator_on(&mut self, device: Device) -> *mut c_void {
        if let Some(known) = self.devices.iter().find(|d| d.device == device) {
            return known.raw;
        }
        let mut like = Tensor::empty([0], (Kind::Float, device));
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: `like` is a live at::Tensor, `error` ERROR_CAPACITY long.
        let raw = unsafe {
            avatargen_stream_new(
                like.as_mut_ptr(),
                self.seed,
                error.as_mut_ptr(),
                ERROR_CAPACITY,
            )
        };
        if raw.is_null() {
            tch::manual_seed(self.seed as i64);
        }
        self.devices.push(DeviceStream { device, raw });
        raw
    }
}

thread_local! {
    static CURRENT: RefCell<Option<Stream>> = const { RefCell::new(None) };
}

static GLOBAL: Mutex<()> = Mutex::new(());

/// Runs `body` with a fresh stream seeded with `seed` as this thread's, and puts the
/// previous one (if any) back afterwards, where it left off.
pub fn with_stream<R>(seed: u64, body: impl FnOnce() -> R) -> R {
    struct Restore(Option<Stream>);
    impl Drop for Restore {
        fn drop(&mut self) {
            let previous = self.0.take();
            CURRENT.with(|c| *c.borrow_mut() = previous);
        }
    }
    let fresh = Stream {
        seed,
        devices: Vec::new(),
    };
    let _restore = Restore(CURRENT.with(|c| c.borrow_mut().replace(fresh)));
    body()
}

/// Runs `body` after `tch::manual_seed(seed)`, holding the process-wide lock of the
/// global generator: for weight initialisation, whose draws tch makes there.
pub fn with_global_seed<R>(seed: u64, body: impl FnOnce() -> R) -> R {
    // A panic while it was held leaves nothing to repair: the next holder reseeds.
    let _held = GLOBAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    tch::manual_seed(seed as i64);
    body()
}

/// U[0, 1) of `shape`, from this thread's stream (torch.rand's numbers).
pub fn rand(shape: &[i64], options: (Kind, Device)) -> Tensor {
    draw(shape, options, false)
}

/// N(0, 1) of `shape`, from this thread's stream (torch.randn's numbers).
pub fn randn(shape: &[i64], options: (Kind, Device)) -> Tensor {
    draw(shape, options, true)
}

fn draw(shape: &[i64], options: (Kind, Device), normal: bool) -> Tensor {
    let global = || {
        if normal {
            Tensor::randn(shape, options)
        } else {
            Tensor::rand(shape, options)
        }
    };
    CURRENT.with(|c| {
        let mut current = c.borrow_mut();
        let Some(stream) = current.as_mut() else {
            return global();
        };
        let generator = stream.generator_on(options.1);
        if generator.is_null() {
            return global();
        }
        let mut out = Tensor::empty(shape, options);
        let mut error = vec![0 as c_char; ERROR_CAPACITY];
        // SAFETY: `generator` is a live generator of `out`'s device, `out` a live
        // at::Tensor, `error` ERROR_CAPACITY long.
        let status = unsafe {
            avatargen_stream_fill(
                generator,
                out.as_mut_ptr(),
                c_int::from(normal),
                error.as_mut_ptr(),
                ERROR_CAPACITY,
            )
        };
        assert!(
            status == 0,
            "random stream: filling a {shape:?} tensor failed: {}",
            message_of(&error)
        );
        out
    })
}

fn message_of(buffer: &[c_char]) -> String {
    // SAFETY: the shim writes a NUL-terminated message within the buffer, which starts
    // zeroed.
    unsafe { CStr::from_ptr(buffer.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPTS: (Kind, Device) = (Kind::Float, Device::Cpu);

    fn close(t: &Tensor, expected: &[f64]) -> bool {
        let got = Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap();
        got.len() == expected.len() && got.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-6)
    }

    // The reference numbers are torch's own (the .venv wheel's Python):
    // `torch.manual_seed(42); torch.randn(5, 3); torch.rand(7)`, then
    // `torch.manual_seed(7); torch.randn(4, dtype=torch.float64)` and
    // `torch.manual_seed(7); torch.randn(40)`, which takes the vectorised path. They are
    // compared with constants, not with the global generator, which other tests in this
    // binary draw from concurrently.
    #[test]
    fn a_stream_draws_what_torch_draws_after_the_same_seed() {
        let (normal, uniform) = with_stream(42, || (randn(&[5, 3], OPTS), rand(&[7], OPTS)));
        let normal = normal.flatten(0, -1);
        assert!(close(
            &normal.narrow(0, 0, 4),
            &[0.33669037, 0.12880941, 0.23446237, 0.23033303]
        ));
        assert!(close(&normal.narrow(0, 14, 1), &[-0.98895991]));
        assert!(close(
            &uniform.narrow(0, 0, 3),
            &[0.88601369, 0.58320957, 0.33764774]
        ));
        assert!(close(&uniform.narrow(0, 6, 1), &[0.55465984]));
        let double = with_stream(7, || randn(&[4], (Kind::Double, Device::Cpu)));
        assert!(close(
            &double,
            &[
                -0.1467950974849952,
                0.7861412987235358,
                0.9468216090039564,
                -1.1143440212610307
            ]
        ));
        let long = with_stream(7, || randn(&[40], OPTS));
        assert!(close(&long.narrow(0, 0, 2), &[-0.82013452, 0.39563116]));
        assert!(close(&long.narrow(0, 39, 1), &[-0.09167717]));
    }

    #[test]
    fn a_stream_is_not_moved_by_draws_or_seeds_elsewhere() {
        let alone = with_stream(9, || {
            let first = randn(&[100], OPTS);
            (first, randn(&[100], OPTS))
        });
        // What another thread would do to the global generator between the stream's two
        // draws: reseed it and draw from it.
        let disturbed = with_stream(9, || {
            let first = randn(&[100], OPTS);
            let _ = with_global_seed(1, || Tensor::randn([1000], OPTS));
            (first, randn(&[100], OPTS))
        });
        assert!(disturbed.0.equal(&alone.0) && disturbed.1.equal(&alone.1));
        assert!(!alone.0.equal(&alone.1));
    }

    #[test]
    fn streams_on_two_threads_draw_alike_while_a_third_reseeds_the_global_generator() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let draws = || {
            with_stream(21, || {
                (0..200)
                    .map(|_| {
                        // Room for the third thread to run between two draws.
                        std::thread::sleep(std::time::Duration::from_micros(100));
                        Vec::<f32>::try_from(randn(&[64], OPTS)).unwrap()
                    })
                    .collect::<Vec<_>>()
            })
        };
        let expected = draws();
        let (running, stop) = (AtomicBool::new(false), AtomicBool::new(false));
        let (a, b) = std::thread::scope(|scope| {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    tch::manual_seed(22);
                    let _ = Tensor::randn([256], OPTS);
                    running.store(true, Ordering::Relaxed);
                }
            });
            while !running.load(Ordering::Relaxed) {
                std::thread::yield_now();
            }
            let a = scope.spawn(draws);
            let b = scope.spawn(draws);
            let out = (a.join().unwrap(), b.join().unwrap());
            stop.store(true, Ordering::Relaxed);
            out
        });
        assert!(a == expected && b == expected);
    }

    #[test]
    fn a_nested_stream_leaves_the_outer_one_where_it_was() {
        let straight = with_stream(5, || {
            let a = rand(&[10], OPTS);
            (a, rand(&[10], OPTS))
        });
        let nested = with_stream(5, || {
            let a = rand(&[10], OPTS);
            let inner = with_stream(6, || rand(&[10], OPTS));
            assert!(inner.equal(&with_stream(6, || rand(&[10], OPTS))));
            (a, rand(&[10], OPTS))
        });
        assert!(nested.0.equal(&straight.0) && nested.1.equal(&straight.1));
    }
}
