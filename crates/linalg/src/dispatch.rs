//! Run-time choice between the AVX2 build of a kernel and the baseline (SSE2) one.
//!
//! The crates build for baseline x86-64; [`multiversion!`](crate::multiversion) compiles a
//! kernel's body twice and picks the AVX2 build when the CPU has it. `std` caches the CPUID
//! answer, so a dispatch is one or two relaxed atomic loads.

#[cfg(any(test, feature = "portable-switch"))]
thread_local! {
    static PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` on this thread with the baseline kernels only (what CPUs without AVX2 run), so
/// that a test can compare both builds on one machine.
#[cfg(any(test, feature = "portable-switch"))]
pub fn with_portable_kernels<T>(f: impl FnOnce() -> T) -> T {
    PORTABLE.with(|p| p.set(true));
    let out = f();
    PORTABLE.with(|p| p.set(false));
    out
}

#[cfg(all(target_arch = "x86_64", any(test, feature = "portable-switch")))]
#[inline]
fn portable() -> bool {
    PORTABLE.with(|p| p.get())
}

#[cfg(all(target_arch = "x86_64", not(any(test, feature = "portable-switch"))))]
#[inline(always)]
fn portable() -> bool {
    false
}

/// Whether the AVX2 builds run on this CPU (and this thread is not inside
/// `with_portable_kernels`).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_avx2() -> bool {
    !portable() && std::is_x86_feature_detected!("avx2")
}

/// Whether the AVX2 + FMA builds run on this CPU (and this thread is not inside
/// `with_portable_kernels`).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_avx2_fma() -> bool {
    !portable() && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// Defines a function twice from one body: once compiled with AVX2 (`avx2 =>`) or AVX2 + FMA
/// (`avx2_fma =>`) enabled, chosen at run time when the CPU has them, once for the baseline
/// target.
///
/// Rust never contracts `a·b + c` into an FMA on its own, so an `avx2` build rounds exactly
/// like the baseline one (it only runs 4-wide); an `avx2_fma` build may use fused
/// multiply-adds in explicit intrinsics and then differs by roundoff.
///
/// ```
/// recede_linalg::multiversion! {
///     avx2 =>
///     /// `Σ xᵢ²`.
///     pub fn sum_of_squares(x: &[f64]) -> f64 {
///         x.iter().map(|v| v * v).sum()
///     }
/// }
/// assert_eq!(sum_of_squares(&[3.0, 4.0]), 25.0);
/// ```
#[macro_export]
macro_rules! multiversion {
    (avx2 => $($item:tt)*) => {
        $crate::multiversion!(@build "avx2", has_avx2; $($item)*);
    };
    (avx2_fma => $($item:tt)*) => {
        $crate::multiversion!(@build "avx2,fma", has_avx2_fma; $($item)*);
    };
    (@build $features:literal, $detect:ident;
        $(#[$attr:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$attr])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn imp($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = $features)]
                unsafe fn fast($($arg: $ty),*) $(-> $ret)? {
                    imp($($arg),*)
                }
                if $crate::dispatch::$detect() {
                    // SAFETY: the CPU has the enabled features (checked just above).
                    return unsafe { fast($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}
