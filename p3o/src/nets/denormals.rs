//! Subnormal floats flushed to zero for a whole computation.
//!
//! Arithmetic that produces or reads a subnormal float (|x| < 1.2·10⁻³⁸ in f32) takes a
//! microcode assist on x86 that costs on the order of a hundred cycles. Training makes
//! them: Adam's first moment of a parameter whose gradient has become zero (a dead ReLU
//! unit, a constant input feature) shrinks by β₁ = 0.9 per step and is subnormal after
//! about 800 steps, and so do the products and updates computed from it. A DVRL gradient
//! step on light-dark took 6.0 ms for its first 800 steps and 11.5 ms by step 2000 with
//! them, 6.1 ms throughout with them flushed (2026-12-15, this project's 2-core machine).
//!
//! [`with_denormals_flushed`] sets the processor's flush-to-zero and
//! denormals-are-zero flags (MXCSR on x86, FPCR on aarch64; through the `no_denormals`
//! crate) for the duration of a closure. The flags belong to a thread and are inherited
//! by the threads it starts, so calling it around a program's work (as the `harness`
//! binary and the examples do in `main`) covers rayon's pool and every other thread the
//! work starts. What changes is only values below the normal range, which become 0.
//! The environment variable [`KEEP_DENORMALS`] (set to anything but `0`) turns it off,
//! for comparisons with runs made before it.

/// The environment variable that keeps subnormal floats (IEEE gradual underflow) when
/// set to anything but `0`.
pub const KEEP_DENORMALS: &str = "P3O_KEEP_DENORMALS";

/// Whether [`KEEP_DENORMALS`] asks to keep subnormal floats.
pub fn keep_requested() -> bool {
    keep_from(std::env::var_os(KEEP_DENORMALS).as_deref())
}

/// The reading of [`KEEP_DENORMALS`]'s value: set and not `0`.
fn keep_from(value: Option<&std::ffi::OsStr>) -> bool {
    value.is_some_and(|v| v != "0")
}

/// Run `f` with subnormal floats flushed to zero on this thread and on every thread `f`
/// starts (unless [`KEEP_DENORMALS`] is set); the previous flags are restored after.
/// Threads that already exist (a rayon pool built before) keep their own flags.
pub fn with_denormals_flushed<T>(f: impl FnOnce() -> T) -> T {
    if keep_requested() { f() } else { flushed(f) }
}

/// [`with_denormals_flushed`] regardless of the environment.
pub fn flushed<T>(f: impl FnOnce() -> T) -> T {
    // SAFETY: only the flush-to-zero and denormals-are-zero bits change (no rounding
    // mode, no exception masks); the code inside cannot tell except by values below the
    // normal range reading and computing as zero, which nothing here depends on.
    unsafe { no_denormals::no_denormals(f) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;

    /// A product whose exact value is subnormal in f32 (1e-40).
    fn subnormal_product() -> f32 {
        black_box(1e-20f32) * black_box(1e-20f32)
    }

    /// A subnormal input read by an addition (DAZ: read as 0).
    fn subnormal_input_sum() -> f32 {
        black_box(f32::from_bits(1)) + black_box(0.0f32)
    }

    #[test]
    fn inside_products_and_inputs_below_the_normal_range_are_zero_and_after_they_are_not() {
        let before = subnormal_product();
        assert!(
            before > 0.0 && !before.is_normal(),
            "gradual underflow by default"
        );
        let (product, input, normal) = flushed(|| {
            (
                subnormal_product(),
                subnormal_input_sum(),
                black_box(1e-18f32) * black_box(1e-18f32),
            )
        });
        assert_eq!(product, 0.0);
        assert_eq!(input, 0.0);
        // Values in the normal range are untouched.
        assert_eq!(normal, 1e-18f32 * 1e-18f32);
        assert!(normal.is_normal());
        // The flags are restored.
        assert_eq!(subnormal_product(), before);
        assert_eq!(subnormal_input_sum(), f32::from_bits(1));
    }

    #[test]
    fn threads_and_a_rayon_pool_started_inside_inherit_the_flags() {
        let (from_thread, from_pool) = flushed(|| {
            let t = std::thread::spawn(subnormal_product)
                .join()
                .expect("thread");
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()
                .expect("pool");
            let p: Vec<f32> = pool.broadcast(|_| subnormal_product());
            (t, p)
        });
        assert_eq!(from_thread, 0.0);
        assert_eq!(from_pool, vec![0.0, 0.0]);
        // A thread started outside keeps gradual underflow.
        let outside = std::thread::spawn(subnormal_product)
            .join()
            .expect("thread");
        assert!(outside > 0.0);
    }

    #[test]
    fn the_environment_switch_is_read_as_documented() {
        // The reading of the value (setting the process-wide variable would race with
        // the other tests).
        let read = |v: Option<&str>| keep_from(v.map(std::ffi::OsStr::new));
        assert!(!read(None) && !read(Some("0")));
        assert!(read(Some("1")) && read(Some("yes")) && read(Some("")));
    }
}
