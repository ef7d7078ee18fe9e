//! sin θ and cos θ together, in plain IEEE arithmetic: musl's (FreeBSD's) kernels and its
//! Cody-Waite reduction by π/2, ported. The detector needs both of the yaw once a sample, and
//! the platform's `sincos` was a tenth of its cost (124 instructions a sample in glibc, with
//! its rounding-mode guard); this is about half that. It is within one ulp of the true value
//! (glibc's is correctly rounded almost always; this is the other neighbour for 3 % of
//! arguments), and it gives the same bits on every machine and every libm: the robot and the
//! server compute the same residuals.
//!
//! The reduction is exact to 151 bits for |θ| < 2²⁰ π/2 (about 1.6 million radians, a
//! quarter of a million turns of an unwrapped yaw); beyond that the libm crate's (musl's
//! code too, with its full Payne-Hanek reduction) is used, never the platform's.

/// 1.5 · 2⁵²: adding and subtracting it rounds to an integer.
const TO_INT: f64 = 6755399441055744.0;
const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
// The constants as musl gives them, bit for bit. π/2 in pieces: each leading part has its low
// bits zero, so that n times it is exact.
const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
const PIO2_1T: f64 = f64::from_bits(0x3DD0_B461_1A62_6331);
const PIO2_2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000);
const PIO2_2T: f64 = f64::from_bits(0x3BA3_198A_2E03_7073);
const PIO2_3: f64 = f64::from_bits(0x3BA3_198A_2E00_0000);
const PIO2_3T: f64 = f64::from_bits(0x397B_839A_2520_49C1);

// sin x ≈ x + S1 x³ + ... + S6 x¹³ on [-π/4, π/4].
const S1: f64 = f64::from_bits(0xBFC5_5555_5555_5549);
const S2: f64 = f64::from_bits(0x3F81_1111_1110_F8A6);
const S3: f64 = f64::from_bits(0xBF2A_01A0_19C1_61D5);
const S4: f64 = f64::from_bits(0x3EC7_1DE3_57B1_FE7D);
const S5: f64 = f64::from_bits(0xBE5A_E5E6_8A2B_9CEB);
const S6: f64 = f64::from_bits(0x3DE5_D93A_5ACF_D57C);

// cos x ≈ 1 - x²/2 + C1 x⁴ + ... + C6 x¹⁴ on [-π/4, π/4].
const C1: f64 = f64::from_bits(0x3FA5_5555_5555_554C);
const C2: f64 = f64::from_bits(0xBF56_C16C_16C1_5177);
const C3: f64 = f64::from_bits(0x3EFA_01A0_19CB_1590);
const C4: f64 = f64::from_bits(0xBE92_7E4F_809C_52AD);
const C5: f64 = f64::from_bits(0x3E21_EE9E_BDB4_B1C4);
const C6: f64 = f64::from_bits(0xBDA8_FAE9_BE88_38D4);

/// The high word of |x|'s bits, as musl compares it (and `exponential`, FreeBSD's code too).
#[inline(always)]
pub(crate) fn high_word(x: f64) -> u32 {
    ((x.to_bits() >> 32) as u32) & 0x7fff_ffff
}

/// The odd polynomial's part beyond x³: `S2 + S3 z + ... + S6 z⁴` for z = x².
#[inline(always)]
fn sin_rest(z: f64) -> f64 {
    let w = z * z;
    S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6)
}

/// sin(x + y) for |x + y| ≤ π/4, y the tail of a reduced argument.
#[inline(always)]
fn kernel_sin(x: f64, y: f64) -> f64 {
    let z = x * x;
    let (r, v) = (sin_rest(z), z * x);
    x - ((z * (0.5 * y - v * r) - y) - v * S1)
}

/// sin x for |x| ≤ π/4 with no tail (musl's `__sin` with `iy = 0`).
#[inline(always)]
fn kernel_sin_plain(x: f64) -> f64 {
    let z = x * x;
    let (r, v) = (sin_rest(z), z * x);
    x + v * (S1 + z * r)
}

/// cos(x + y) for |x + y| ≤ π/4.
#[inline(always)]
fn kernel_cos(x: f64, y: f64) -> f64 {
    let z = x * x;
    let w = z * z;
    let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + (z * r - x * y))
}

/// `r - f (head + tail)` as (r', w) with the result `r' - w`: one more piece of π/2 off.
#[inline(always)]
fn take_piece(r: f64, f: f64, head: f64, tail: f64) -> (f64, f64) {
    let w = f * head;
    let next = r - w;
    (next, f * tail - ((r - next) - w))
}

/// x - n π/2 as a head and tail, and n, for |x| < 2²⁰ π/2 (musl's `__rem_pio2`, medium case).
#[inline(always)]
fn reduce(x: f64) -> (f64, f64, i32) {
    // musl then corrects the quotient by one where a directed rounding mode made it off by
    // one; Rust's floating point always rounds to nearest.
    let f = x * INV_PIO2 + TO_INT - TO_INT;
    let mut r = x - f * PIO2_1;
    let mut w = f * PIO2_1T;
    let mut y0 = r - w;
    let exponent = |v: f64| ((v.to_bits() >> 52) & 0x7ff) as i32;
    let ex = (high_word(x) >> 20) as i32;
    if ex - exponent(y0) > 16 {
        // Cancellation: a second piece of π/2, good to 118 bits.
        (r, w) = take_piece(r, f, PIO2_2, PIO2_2T);
        y0 = r - w;
        if ex - exponent(y0) > 49 {
            // And a third, good to 151 bits: enough for every double in range.
            (r, w) = take_piece(r, f, PIO2_3, PIO2_3T);
            y0 = r - w;
        }
    }
    (y0, (r - y0) - w, f as i32)
}

/// (sin x, cos x), within one ulp of each.
// Inlined into both builds of `Detector::push` (`detector::wide`).
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    let ix = high_word(x);
    if ix <= 0x3fe9_21fb {
        // |x| ≤ π/4: no reduction.
        if ix < 0x3e46_a09e {
            // |x| < 2⁻²⁷√2: sin x rounds to x and cos x to 1.
            return (x, 1.0);
        }
        return (kernel_sin_plain(x), kernel_cos(x, 0.0));
    }
    if ix >= 0x4139_21fb {
        return beyond_reduction(x);
    }
    let (y0, y1, n) = reduce(x);
    let (s, c) = (kernel_sin(y0, y1), kernel_cos(y0, y1));
    match n & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Beyond the reduction's range, and infinities and NaN: the libm crate (musl's code, as
/// ours), not the platform's, so that every machine gives the same bits. Out of line: inlined,
/// its two calls would be room in every caller of the common path.
#[cold]
#[inline(never)]
fn beyond_reduction(x: f64) -> (f64, f64) {
    (libm::sin(x), libm::cos(x))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// How many representable doubles lie between a and b.
    pub(crate) fn ulps(a: f64, b: f64) -> u64 {
        let key = |v: f64| {
            let i = v.to_bits() as i64;
            if i < 0 { i64::MIN - i } else { i }
        };
        key(a).abs_diff(key(b))
    }

    /// A deterministic spread of arguments: xorshift, scaled.
    fn arguments(n: usize, scale: f64) -> impl Iterator<Item = f64> {
        let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
        (0..n).map(move |_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale
        })
    }

    #[test]
    fn within_one_ulp_of_the_platform_everywhere_a_yaw_can_be() {
        let mut differ = 0;
        let mut total = 0;
        for scale in [0.7, 4.0, 100.0, 1e4, 1.6e6] {
            for x in arguments(200_000, scale) {
                let (s, c) = sin_cos(x);
                let (rs, rc) = x.sin_cos();
                assert!(ulps(s, rs) <= 1, "sin {x:e}: {s:e} against {rs:e}");
                assert!(ulps(c, rc) <= 1, "cos {x:e}: {c:e} against {rc:e}");
                differ += usize::from(s != rs) + usize::from(c != rc);
                total += 2;
            }
        }
        // glibc's is correctly rounded almost everywhere, musl's kernels not always: here 3 %
        // of results (60,209 of 2,000,000) are the other neighbour of the true value. A
        // kernel off by a constant ulp would differ nearly everywhere.
        assert!(differ * 20 < total, "{differ} of {total} differ");
    }

    /// The same bits as the libm crate (musl's sin and cos, which ours ports) for 10⁶
    /// arguments: half of them any finite double (every exponent), half within the yaws a
    /// vehicle reaches.
    #[test]
    fn bit_for_bit_the_libm_crate_over_the_whole_range() {
        let mut s: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let any = std::iter::repeat_with(|| f64::from_bits(next()))
            .filter(|x| x.is_finite())
            .take(500_000);
        let yaws = [0.7, 4.0, 100.0, 1e4, 1.6e6, 1e7]
            .into_iter()
            .flat_map(|scale| arguments(500_000 / 6 + 1, scale));
        let mut n = 0;
        for x in any.chain(yaws).take(1_000_000) {
            let (s, c) = sin_cos(x);
            assert_eq!(s.to_bits(), libm::sin(x).to_bits(), "sin {x:e}");
            assert_eq!(c.to_bits(), libm::cos(x).to_bits(), "cos {x:e}");
            n += 1;
        }
        assert_eq!(n, 1_000_000);
    }

    #[test]
    fn near_multiples_of_a_quarter_turn_the_reduction_keeps_its_bits() {
        // Where x - nπ/2 cancels, the second and third pieces of π/2 matter.
        for n in 1..2000 {
            let x = n as f64 * std::f64::consts::FRAC_PI_2;
            for x in [
                x,
                f64::from_bits(x.to_bits() + 1),
                f64::from_bits(x.to_bits() - 1),
            ] {
                let (s, c) = sin_cos(x);
                let (rs, rc) = x.sin_cos();
                // The result there is tiny: compare absolutely, to a tenth of an ulp of 1.
                assert!((s - rs).abs() <= 1e-17 + 1e-15 * rs.abs(), "sin {x:e}");
                assert!((c - rc).abs() <= 1e-17 + 1e-15 * rc.abs(), "cos {x:e}");
            }
        }
    }

    #[test]
    fn exact_values_and_the_edges() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        assert!(sin_cos(-0.0).0.is_sign_negative());
        assert_eq!(sin_cos(1e-300), (1e-300, 1.0));
        let (s, c) = sin_cos(std::f64::consts::FRAC_PI_6);
        assert!((s - 0.5).abs() <= f64::EPSILON / 2.0, "{s}");
        assert!((c - 0.75f64.sqrt()).abs() <= f64::EPSILON, "{c}");
        // Signs by quadrant.
        let (s, c) = sin_cos(2.0);
        assert!(s > 0.0 && c < 0.0);
        let (s, c) = sin_cos(-2.0);
        assert!(s < 0.0 && c < 0.0);
        let (s, c) = sin_cos(4.0);
        assert!(s < 0.0 && c < 0.0);
        let (s, c) = sin_cos(5.0);
        assert!(s < 0.0 && c > 0.0);
        // Outside the reduction's range: the libm crate's.
        assert_eq!(sin_cos(1e7), (libm::sin(1e7), libm::cos(1e7)));
        assert!(sin_cos(f64::NAN).0.is_nan() && sin_cos(f64::INFINITY).1.is_nan());
    }
}
