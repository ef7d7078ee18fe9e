//! e^x and e^x - 1 in plain IEEE arithmetic: FreeBSD's `e_exp.c` and `s_expm1.c` (musl's
//! `exp` before 1.1.20, and its `expm1`), ported. Every interval of a stream with jittered
//! stamps takes eight of them (Φ, Γ and Γ₁ of the bank and of the friction filter, and the
//! decays of the residual filter, the bias bound and the forgetting), and the platform's cost
//! 350 instructions a sample there: calls through glibc's wrappers, each picking a build for
//! the processor. These are inlined for the arguments an interval gives, and the bank's four
//! are one vector operation ([`exp_m1_lanes`]).
//!
//! Both are within one ulp of the true value, as glibc's are, and give the same bits on every
//! machine and every libm, which the platform's need not (glibc picks its build for the
//! processor at run time; musl's and a robot's vendor libm are other code): the robot and the
//! server, and a vehicle's watch moved between two nodes, compute the same residuals. The
//! tests check them bit for bit against the `libm` crate's port of the same code.

use crate::trig::high_word;

/// ln 2 in two pieces: the leading one has its low bits zero, so that k times it is exact.
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
const INV_LN2: f64 = f64::from_bits(0x3FF7_1547_652B_82FE);

// exp's rational kernel: R(x²) ≈ x (e^x + 1)/(e^x - 1) - 2, to 2⁻⁵⁹.
const P1: f64 = f64::from_bits(0x3FC5_5555_5555_553E);
const P2: f64 = f64::from_bits(0xBF66_C16C_16BE_BD93);
const P3: f64 = f64::from_bits(0x3F11_566A_AF25_DE2C);
const P4: f64 = f64::from_bits(0xBEBB_BD41_C5D2_6BF1);
const P5: f64 = f64::from_bits(0x3E66_3769_72BE_A4D0);

// expm1's: R(z) ≈ 1 + Q1 z + ... + Q5 z⁵ for z = x²/2.
const Q1: f64 = f64::from_bits(0xBFA1_1111_1111_10F4);
const Q2: f64 = f64::from_bits(0x3F5A_01A0_19FE_5585);
const Q3: f64 = f64::from_bits(0xBF14_CE19_9EAA_DBB7);
const Q4: f64 = f64::from_bits(0x3ED0_CFCA_86E6_5239);
const Q5: f64 = f64::from_bits(0xBE8A_FDB7_6E09_C32D);

/// 2¹⁰²³.
const TWO_1023: f64 = f64::from_bits(0x7FE0_0000_0000_0000);
/// Above ln(f64::MAX) both overflow.
const OVERFLOW: f64 = f64::from_bits(0x4086_2E42_FEFA_39EF);
/// Below ln(2⁻¹⁰⁷⁴) e^x rounds to 0.
const UNDERFLOW: f64 = f64::from_bits(0xC087_4910_D52D_3051);

/// |x| ≤ ln2/2: no reduction (for both functions).
const HALF_LN2: u32 = 0x3fd6_2e42;
/// |x| < 2⁻⁵⁴: e^x - 1 rounds to x.
const EXPM1_TINY: u32 = 0x3c90_0000;
/// |x| ≤ 2⁻²⁸: e^x rounds to 1 + x.
const EXP_TINY: u32 = 0x3e30_0000;

/// e^x, within one ulp.
// Inlined into both builds of `Detector::push` (`detector::wide`): an interval's decays take
// the first branch.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let hx = high_word(x);
    if hx <= HALF_LN2 && hx > EXP_TINY {
        let c = exp_rational(x);
        return 1.0 + (x * c / (2.0 - c) + x);
    }
    exp_reduced(x)
}

/// exp's kernel for |x| ≤ ln2/2: `c = x - x² R(x²)`, with `e^x = 1 + x + x c / (2 - c)`.
#[inline(always)]
fn exp_rational(x: f64) -> f64 {
    let xx = x * x;
    x - xx * (P1 + xx * (P2 + xx * (P3 + xx * (P4 + xx * P5))))
}

/// [`exp`] beyond ln2/2 and below 2⁻²⁸, and its special cases.
#[inline(never)]
fn exp_reduced(x: f64) -> f64 {
    let hx = high_word(x);
    let negative = x.is_sign_negative();
    if hx >= 0x4086_232b {
        // |x| ≥ 708.39: overflow, underflow, or an infinity or NaN.
        if x.is_nan() {
            return x;
        }
        if x > OVERFLOW {
            return x * TWO_1023;
        }
        if x < UNDERFLOW {
            return 0.0;
        }
    }
    if hx <= EXP_TINY {
        return 1.0 + x;
    }
    let k = if hx >= 0x3ff0_a2b2 {
        // |x| ≥ 1.5 ln2.
        (INV_LN2 * x + if negative { -0.5 } else { 0.5 }) as i32
    } else if negative {
        -1
    } else {
        1
    };
    let hi = x - f64::from(k) * LN2_HI;
    let lo = f64::from(k) * LN2_LO;
    let x = hi - lo;
    let c = exp_rational(x);
    let y = 1.0 + (x * c / (2.0 - c) - lo + hi);
    scale(y, k)
}

/// y·2ⁿ, through the subnormal range as musl's `scalbn` goes.
fn scale(mut y: f64, mut n: i32) -> f64 {
    const TWO_M1022_53: f64 = f64::from_bits(0x0360_0000_0000_0000); // 2⁻¹⁰²² · 2⁵³
    if n > 1023 {
        y *= TWO_1023;
        n -= 1023;
        if n > 1023 {
            y *= TWO_1023;
            n = (n - 1023).min(1023);
        }
    } else if n < -1022 {
        y *= TWO_M1022_53;
        n += 1022 - 53;
        if n < -1022 {
            y *= TWO_M1022_53;
            n = (n + 1022 - 53).max(-1022);
        }
    }
    y * f64::from_bits(((0x3ff + n) as u64) << 52)
}

/// e^x - 1 for ln2/2 ≥ |x| ≥ 2⁻⁵⁴, where no reduction is needed: one lane's arithmetic of
/// [`exp_m1_lanes`].
#[inline(always)]
fn exp_m1_primary(x: f64) -> f64 {
    let (hxs, e) = exp_m1_kernel(x);
    x - (x * e - hxs)
}

/// expm1's kernel for |x| ≤ ln2/2: `x²/2` and the correction `e` of
/// `e^x - 1 = x - (x e - x²/2)`.
#[inline(always)]
fn exp_m1_kernel(x: f64) -> (f64, f64) {
    let hfx = 0.5 * x;
    let hxs = x * hfx;
    let r1 = 1.0 + hxs * (Q1 + hxs * (Q2 + hxs * (Q3 + hxs * (Q4 + hxs * Q5))));
    let t = 3.0 - r1 * hfx;
    (hxs, hxs * ((r1 - t) / (6.0 - x * t)))
}

/// Whether [`exp_m1_primary`] is [`exp_m1`] at x.
#[inline(always)]
fn exp_m1_is_primary(x: f64) -> bool {
    let hx = high_word(x);
    (EXPM1_TINY..=HALF_LN2).contains(&hx)
}

/// e^x - 1, within one ulp, and accurate where e^x is near 1.
#[inline(always)]
pub fn exp_m1(x: f64) -> f64 {
    if exp_m1_is_primary(x) {
        return exp_m1_primary(x);
    }
    exp_m1_reduced(x)
}

/// [`exp_m1`] of four arguments at once: one vector operation where none needs a reduction
/// (the bank's modes over an interval), lane by lane otherwise.
#[inline(always)]
pub fn exp_m1_lanes(x: [f64; 4]) -> [f64; 4] {
    if !x.iter().all(|&x| exp_m1_is_primary(x)) {
        return exp_m1_each(x);
    }
    let mut y = [0.0; 4];
    for (y, x) in y.iter_mut().zip(x) {
        *y = exp_m1_primary(x);
    }
    y
}

/// [`exp_m1_lanes`] where a lane needs a reduction: a low rate's intervals with fast poles.
#[inline(never)]
fn exp_m1_each(x: [f64; 4]) -> [f64; 4] {
    std::array::from_fn(|k| exp_m1(x[k]))
}

/// [`exp_m1`] beyond ln2/2 and below 2⁻⁵⁴, and its special cases.
#[inline(never)]
fn exp_m1_reduced(x: f64) -> f64 {
    let hx = high_word(x);
    let negative = x.is_sign_negative();
    if hx >= 0x4043_687a {
        // |x| ≥ 56 ln2: e^x - 1 is -1 or e^x, or it overflows.
        if x.is_nan() {
            return x;
        }
        if negative {
            return -1.0;
        }
        if x > OVERFLOW {
            return x * TWO_1023;
        }
    }
    if hx < EXPM1_TINY {
        return x;
    }
    let (hi, lo, k) = if hx < 0x3ff0_a2b2 {
        // |x| < 1.5 ln2.
        if negative {
            (x + LN2_HI, -LN2_LO, -1)
        } else {
            (x - LN2_HI, LN2_LO, 1)
        }
    } else {
        let k = (INV_LN2 * x + if negative { -0.5 } else { 0.5 }) as i32;
        let t = f64::from(k);
        (x - t * LN2_HI, t * LN2_LO, k)
    };
    let x = hi - lo;
    let c = (hi - x) - lo;
    let (hxs, e) = exp_m1_kernel(x);
    let e = (x * (e - c) - c) - hxs;
    // e^x ≈ 2^k (x - e + 1).
    match k {
        -1 => return 0.5 * (x - e) - 0.5,
        1 if x < -0.25 => return -2.0 * (e - (x + 0.5)),
        1 => return 1.0 + 2.0 * (x - e),
        _ => {}
    }
    let two_k = f64::from_bits(((0x3ff + k) as u64) << 52);
    if !(0..=56).contains(&k) {
        let y = x - e + 1.0;
        let y = if k == 1024 {
            y * 2.0 * TWO_1023
        } else {
            y * two_k
        };
        return y - 1.0;
    }
    let two_minus_k = f64::from_bits(((0x3ff - k) as u64) << 52);
    if k < 20 {
        (x - e + (1.0 - two_minus_k)) * two_k
    } else {
        (x - (e + two_minus_k) + 1.0) * two_k
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trig::tests::ulps;

    /// A deterministic spread of doubles: every sign, exponent and mantissa (xorshift bits),
    /// then arguments of the size an interval gives, and the functions' edges.
    fn arguments() -> Vec<f64> {
        let mut s: u64 = 0x2545_f491_4f6c_dd1d;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut xs: Vec<f64> = (0..200_000).map(|_| f64::from_bits(next())).collect();
        for scale in [1e-18, 1e-9, 1e-3, 0.05, 0.35, 0.7, 1.1, 5.0, 40.0, 800.0] {
            xs.extend(
                (0..50_000)
                    .map(|_| ((next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale),
            );
        }
        let edges = [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MAX,
            f64::MIN,
            0.5 * std::f64::consts::LN_2,
            1.5 * std::f64::consts::LN_2,
            56.0 * std::f64::consts::LN_2,
            OVERFLOW,
            UNDERFLOW,
            709.79,
            -708.39,
            -745.13,
            -745.14,
            -800.0,
            2f64.powi(-28),
            2f64.powi(-54),
        ];
        for x in edges {
            xs.push(x);
            xs.push(f64::from_bits(x.to_bits().wrapping_add(1)));
            xs.push(f64::from_bits(x.to_bits().wrapping_sub(1)));
        }
        xs
    }

    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn bit_for_bit_the_ported_code() {
        for x in arguments() {
            assert!(same(exp(x), libm::exp(x)), "exp({x:e}) = {:e}", exp(x));
            assert!(same(exp_m1(x), libm::expm1(x)), "expm1({x:e})");
        }
    }

    #[test]
    fn four_lanes_are_four_calls() {
        let xs = arguments();
        // Windows of four: all in the primary range, mixed, and all beyond it.
        for w in xs.windows(4).step_by(3) {
            let x = [w[0], w[1], w[2], w[3]];
            let lanes = exp_m1_lanes(x);
            for (l, x) in lanes.iter().zip(x) {
                assert!(same(*l, exp_m1(x)), "{x:e}");
            }
        }
        let small = [-0.02, -0.025, -0.3, 1e-6];
        assert!(small.iter().all(|&x| exp_m1_is_primary(x)));
        assert_eq!(exp_m1_lanes(small), small.map(libm::expm1));
    }

    #[test]
    fn within_one_ulp_of_the_platform() {
        let (mut differ, mut total) = (0, 0);
        for x in arguments().into_iter().filter(|x| x.abs() < 700.0) {
            let (e, m) = (exp(x), exp_m1(x));
            assert!(
                ulps(e, x.exp()) <= 1,
                "exp({x:e}): {e:e} against {:e}",
                x.exp()
            );
            assert!(ulps(m, x.exp_m1()) <= 1, "expm1({x:e}): {m:e}");
            differ += usize::from(e != x.exp()) + usize::from(m != x.exp_m1());
            total += 2;
        }
        // Off by a constant ulp, or with a wrong constant, they would differ nearly everywhere.
        assert!(differ * 10 < total, "{differ} of {total} differ");
    }
}
