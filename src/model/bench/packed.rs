//! The lanes of four or eight cores in AVX2 or AVX-512 registers (constant flywheels:
//! [`constant_lanes`]; free VMI ones: [`slider_lanes`]): `Core::step`'s operations in its order.
//!
//! Each lane does the same operations as `Core::step` in the same order, so it gets the same
//! numbers, with the event tests as lane masks. The step is written once, over [`Pack`]: four
//! f64 in a `__m256d` ([`F64x4`]), eight in two ([`F64x4x2`], two dependency chains the
//! processor overlaps) or in a `__m512d` ([`F64x8`]). The entry points are compiled for their
//! instruction set and run only where [`supported`] found the processor has it.

use super::{Clock, Core, Mode, ONE_THIRD, StepMatrix};
use std::arch::x86_64::*;
use std::ops::{Add, BitAnd, BitOr, Div, Mul, Sub};

/// The lanes' inputs, step and clock, and where their forces at the samples go.
pub(super) struct Run<'a, 'b> {
    pub inputs: &'a [&'b [f64]],
    pub shared: bool,
    pub h: f64,
    pub clock: &'a mut Clock,
    pub forces: &'a mut [Vec<f64>],
    /// Eight lanes in an AVX-512 register where the processor has one (else in two AVX2 ones).
    pub avx512: bool,
}

/// Whether the processor runs `W` lanes packed: four or eight (in two registers) with AVX2;
/// eight in one register with AVX-512 (F) as well, [`avx512`].
#[inline(always)]
pub(super) fn supported(w: usize) -> bool {
    matches!(w, 4 | 8) && std::arch::is_x86_feature_detected!("avx2")
}

/// Whether the processor has AVX-512 (F).
#[inline(always)]
fn avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

/// `W` packed f64 and their lane masks: the operations of the lanes' step.
///
/// A value is made only by the unsafe [`Pack::load`] and [`Pack::splat`], whose callers must
/// have checked that the processor has the instructions ([`supported`]); the operations on a
/// value that exists are then safe.
pub(super) trait Pack<const W: usize>:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    type Mask: LaneMask;
    /// # Safety
    /// The processor has the instructions of the pack.
    unsafe fn load(a: [f64; W]) -> Self;
    /// # Safety
    /// As [`Pack::load`].
    unsafe fn splat(a: f64) -> Self;
    /// # Safety
    /// As [`Pack::load`].
    unsafe fn mask(bits: u32) -> Self::Mask;
    fn store(self) -> [f64; W];
    fn max(self, b: Self) -> Self;
    /// The sign bit cleared (`f64::abs`).
    fn abs(self) -> Self;
    /// The sign bit flipped.
    fn neg(self) -> Self;
    /// `self` with the sign of `b` (`f64::copysign`).
    fn copysign(self, b: Self) -> Self;
    /// `b` in the lanes of `m`, `self` in the others.
    fn blend(self, b: Self, m: Self::Mask) -> Self;
    fn le(self, b: Self) -> Self::Mask;
    fn lt(self, b: Self) -> Self::Mask;
    fn gt(self, b: Self) -> Self::Mask;
    fn ge(self, b: Self) -> Self::Mask;
    fn eq(self, b: Self) -> Self::Mask;
    fn ne(self, b: Self) -> Self::Mask;
}

/// The lanes for which a test holds.
pub(super) trait LaneMask: Copy + BitAnd<Output = Self> + BitOr<Output = Self> {
    /// The lanes of `b` not in `self`.
    fn andnot(self, b: Self) -> Self;
    /// Bit `l` set where lane `l` is.
    fn bits(self) -> u32;
    /// The lanes of `a` among those of `self`, of `b` among the others.
    fn pick(self, a: Self, b: Self) -> Self;
}

/// Four f64 in an AVX2 register.
#[derive(Clone, Copy)]
pub(super) struct F64x4(__m256d);

/// The lanes of [`F64x4`], each all ones or all zeros.
#[derive(Clone, Copy)]
pub(super) struct Mask4(__m256d);

/// Eight f64 in an AVX-512 register.
#[derive(Clone, Copy)]
pub(super) struct F64x8(__m512d);

/// The lanes of [`F64x8`], a bit each.
#[derive(Clone, Copy)]
pub(super) struct Mask8(__mmask8);

/// Eight f64 in two AVX2 registers: two independent dependency chains, which the processor
/// overlaps.
#[derive(Clone, Copy)]
pub(super) struct F64x4x2(__m256d, __m256d);

/// The lanes of [`F64x4x2`], as [`Mask4`] halves.
#[derive(Clone, Copy)]
pub(super) struct Mask4x2(__m256d, __m256d);

/// The binary operators of a pack, each one instruction.
macro_rules! operators {
    ($pack:ident: $($trait:ident $method:ident $intrinsic:ident),+) => {
        $(impl $trait for $pack {
            type Output = $pack;
            #[inline(always)]
            fn $method(self, b: $pack) -> $pack {
                // SAFETY: a pack exists only where the processor has its instructions (`Pack`).
                unsafe { $pack($intrinsic(self.0, b.0)) }
            }
        })+
    };
}

operators!(F64x4: Add add _mm256_add_pd, Sub sub _mm256_sub_pd, Mul mul _mm256_mul_pd, Div div _mm256_div_pd);
operators!(F64x8: Add add _mm512_add_pd, Sub sub _mm512_sub_pd, Mul mul _mm512_mul_pd, Div div _mm512_div_pd);
operators!(Mask4: BitAnd bitand _mm256_and_pd, BitOr bitor _mm256_or_pd);

/// The binary operators of a pack of two registers, one instruction on each.
macro_rules! pair_operators {
    ($pack:ident: $($trait:ident $method:ident $intrinsic:ident),+) => {
        $(impl $trait for $pack {
            type Output = $pack;
            #[inline(always)]
            fn $method(self, b: $pack) -> $pack {
                // SAFETY: a pack exists only where the processor has its instructions (`Pack`).
                unsafe { $pack($intrinsic(self.0, b.0), $intrinsic(self.1, b.1)) }
            }
        })+
    };
}

pair_operators!(F64x4x2: Add add _mm256_add_pd, Sub sub _mm256_sub_pd, Mul mul _mm256_mul_pd, Div div _mm256_div_pd);
pair_operators!(Mask4x2: BitAnd bitand _mm256_and_pd, BitOr bitor _mm256_or_pd);

impl Mask4x2 {
    #[inline(always)]
    fn halves(self) -> (Mask4, Mask4) {
        (Mask4(self.0), Mask4(self.1))
    }
}

impl LaneMask for Mask4x2 {
    #[inline(always)]
    fn andnot(self, b: Mask4x2) -> Mask4x2 {
        let ((a0, a1), (b0, b1)) = (self.halves(), b.halves());
        Mask4x2(a0.andnot(b0).0, a1.andnot(b1).0)
    }
    #[inline(always)]
    fn bits(self) -> u32 {
        let (a0, a1) = self.halves();
        a0.bits() | a1.bits() << 4
    }
    #[inline(always)]
    fn pick(self, a: Mask4x2, b: Mask4x2) -> Mask4x2 {
        let ((m0, m1), (a0, a1), (b0, b1)) = (self.halves(), a.halves(), b.halves());
        Mask4x2(m0.pick(a0, b0).0, m1.pick(a1, b1).0)
    }
}

impl BitAnd for Mask8 {
    type Output = Mask8;
    #[inline(always)]
    fn bitand(self, b: Mask8) -> Mask8 {
        Mask8(self.0 & b.0)
    }
}

impl BitOr for Mask8 {
    type Output = Mask8;
    #[inline(always)]
    fn bitor(self, b: Mask8) -> Mask8 {
        Mask8(self.0 | b.0)
    }
}

impl LaneMask for Mask4 {
    #[inline(always)]
    fn andnot(self, b: Mask4) -> Mask4 {
        // SAFETY: as the operators'.
        unsafe { Mask4(_mm256_andnot_pd(self.0, b.0)) }
    }
    #[inline(always)]
    fn bits(self) -> u32 {
        // SAFETY: as the operators'.
        unsafe { _mm256_movemask_pd(self.0) as u32 }
    }
    #[inline(always)]
    fn pick(self, a: Mask4, b: Mask4) -> Mask4 {
        // SAFETY: as the operators'.
        unsafe { Mask4(_mm256_blendv_pd(b.0, a.0, self.0)) }
    }
}

impl LaneMask for Mask8 {
    #[inline(always)]
    fn andnot(self, b: Mask8) -> Mask8 {
        Mask8(!self.0 & b.0)
    }
    #[inline(always)]
    fn bits(self) -> u32 {
        u32::from(self.0)
    }
    #[inline(always)]
    fn pick(self, a: Mask8, b: Mask8) -> Mask8 {
        Mask8((self.0 & a.0) | (!self.0 & b.0))
    }
}

/// The compares of a pack, each an instruction (`$cmp` with its predicate), in a `Pack` impl.
macro_rules! compares {
    ($pack:ident, $mask:ident, $cmp:ident) => {
        compares!(@ $pack, $mask, $cmp, le _CMP_LE_OQ, lt _CMP_LT_OQ, gt _CMP_GT_OQ, ge _CMP_GE_OQ,
            eq _CMP_EQ_OQ, ne _CMP_NEQ_OQ);
    };
    (@ $pack:ident, $mask:ident, $cmp:ident, $($name:ident $predicate:ident),+) => {
        $(#[inline(always)]
        fn $name(self, b: $pack) -> $mask {
            unsafe { $mask($cmp::<$predicate>(self.0, b.0)) }
        })+
    };
}

/// The compares of [`F64x4x2`], each [`F64x4`]'s on both halves, in its `Pack` impl.
macro_rules! pair_compares {
    () => {
        pair_compares!(@ le, lt, gt, ge, eq, ne);
    };
    (@ $($name:ident),+) => {
        $(#[inline(always)]
        fn $name(self, b: F64x4x2) -> Mask4x2 {
            self.compare(b, F64x4::$name)
        })+
    };
}

// SAFETY of the blocks of both impls: the processor has the pack's instructions, as it has
// wherever a pack exists (`Pack`), and the unsafe functions' callers checked it.
impl Pack<4> for F64x4 {
    type Mask = Mask4;
    #[inline(always)]
    unsafe fn load(a: [f64; 4]) -> F64x4 {
        unsafe { F64x4(_mm256_loadu_pd(a.as_ptr())) }
    }
    #[inline(always)]
    unsafe fn splat(a: f64) -> F64x4 {
        unsafe { F64x4(_mm256_set1_pd(a)) }
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> Mask4 {
        let m = |l: u32| -i64::from(bits & (1 << l) != 0);
        unsafe { Mask4(_mm256_castsi256_pd(_mm256_set_epi64x(m(3), m(2), m(1), m(0)))) }
    }
    #[inline(always)]
    fn store(self) -> [f64; 4] {
        let mut a = [0.0; 4];
        // SAFETY: as the operators'.
        unsafe { _mm256_storeu_pd(a.as_mut_ptr(), self.0) };
        a
    }
    #[inline(always)]
    fn max(self, b: F64x4) -> F64x4 {
        unsafe { F64x4(_mm256_max_pd(self.0, b.0)) }
    }
    #[inline(always)]
    fn abs(self) -> F64x4 {
        unsafe { F64x4(_mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0)) }
    }
    #[inline(always)]
    fn neg(self) -> F64x4 {
        unsafe { F64x4(_mm256_xor_pd(self.0, _mm256_set1_pd(-0.0))) }
    }
    #[inline(always)]
    fn copysign(self, b: F64x4) -> F64x4 {
        unsafe {
            let sign = _mm256_set1_pd(-0.0);
            F64x4(_mm256_or_pd(_mm256_andnot_pd(sign, self.0), _mm256_and_pd(sign, b.0)))
        }
    }
    #[inline(always)]
    fn blend(self, b: F64x4, m: Mask4) -> F64x4 {
        unsafe { F64x4(_mm256_blendv_pd(self.0, b.0, m.0)) }
    }
    compares!(F64x4, Mask4, _mm256_cmp_pd);
}

impl Pack<8> for F64x8 {
    type Mask = Mask8;
    #[inline(always)]
    unsafe fn load(a: [f64; 8]) -> F64x8 {
        unsafe { F64x8(_mm512_loadu_pd(a.as_ptr())) }
    }
    #[inline(always)]
    unsafe fn splat(a: f64) -> F64x8 {
        unsafe { F64x8(_mm512_set1_pd(a)) }
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> Mask8 {
        Mask8(bits as __mmask8)
    }
    #[inline(always)]
    fn store(self) -> [f64; 8] {
        let mut a = [0.0; 8];
        // SAFETY: as the operators'.
        unsafe { _mm512_storeu_pd(a.as_mut_ptr(), self.0) };
        a
    }
    #[inline(always)]
    fn max(self, b: F64x8) -> F64x8 {
        unsafe { F64x8(_mm512_max_pd(self.0, b.0)) }
    }
    #[inline(always)]
    fn abs(self) -> F64x8 {
        unsafe { F64x8(_mm512_abs_pd(self.0)) }
    }
    #[inline(always)]
    fn neg(self) -> F64x8 {
        unsafe {
            let sign = _mm512_set1_epi64(i64::MIN);
            F64x8(_mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(self.0), sign)))
        }
    }
    #[inline(always)]
    fn copysign(self, b: F64x8) -> F64x8 {
        unsafe {
            let sign = _mm512_set1_epi64(i64::MIN);
            let magnitude = _mm512_andnot_si512(sign, _mm512_castpd_si512(self.0));
            F64x8(_mm512_castsi512_pd(_mm512_or_si512(magnitude, _mm512_and_si512(sign, _mm512_castpd_si512(b.0)))))
        }
    }
    #[inline(always)]
    fn blend(self, b: F64x8, m: Mask8) -> F64x8 {
        unsafe { F64x8(_mm512_mask_blend_pd(m.0, self.0, b.0)) }
    }
    compares!(F64x8, Mask8, _mm512_cmp_pd_mask);
}

impl F64x4x2 {
    #[inline(always)]
    fn halves(self) -> (F64x4, F64x4) {
        (F64x4(self.0), F64x4(self.1))
    }

    #[inline(always)]
    fn of(lo: F64x4, hi: F64x4) -> F64x4x2 {
        F64x4x2(lo.0, hi.0)
    }

    /// `f` on each half.
    #[inline(always)]
    fn each(self, f: impl Fn(F64x4) -> F64x4) -> F64x4x2 {
        let (a0, a1) = self.halves();
        F64x4x2::of(f(a0), f(a1))
    }

    /// `f` on the halves of `self` and `b`.
    #[inline(always)]
    fn with(self, b: F64x4x2, f: impl Fn(F64x4, F64x4) -> F64x4) -> F64x4x2 {
        let ((a0, a1), (b0, b1)) = (self.halves(), b.halves());
        F64x4x2::of(f(a0, b0), f(a1, b1))
    }

    /// A compare on each half.
    #[inline(always)]
    fn compare(self, b: F64x4x2, f: impl Fn(F64x4, F64x4) -> Mask4) -> Mask4x2 {
        let ((a0, a1), (b0, b1)) = (self.halves(), b.halves());
        Mask4x2(f(a0, b0).0, f(a1, b1).0)
    }
}

impl Pack<8> for F64x4x2 {
    type Mask = Mask4x2;
    #[inline(always)]
    unsafe fn load(a: [f64; 8]) -> F64x4x2 {
        unsafe { F64x4x2(_mm256_loadu_pd(a.as_ptr()), _mm256_loadu_pd(a[4..].as_ptr())) }
    }
    #[inline(always)]
    unsafe fn splat(a: f64) -> F64x4x2 {
        unsafe { F64x4x2(_mm256_set1_pd(a), _mm256_set1_pd(a)) }
    }
    #[inline(always)]
    unsafe fn mask(bits: u32) -> Mask4x2 {
        unsafe { Mask4x2(F64x4::mask(bits & 0b1111).0, F64x4::mask(bits >> 4).0) }
    }
    #[inline(always)]
    fn store(self) -> [f64; 8] {
        let mut a = [0.0; 8];
        let (lo, hi) = self.halves();
        a[..4].copy_from_slice(&lo.store());
        a[4..].copy_from_slice(&hi.store());
        a
    }
    #[inline(always)]
    fn max(self, b: F64x4x2) -> F64x4x2 {
        self.with(b, F64x4::max)
    }
    #[inline(always)]
    fn abs(self) -> F64x4x2 {
        self.each(F64x4::abs)
    }
    #[inline(always)]
    fn neg(self) -> F64x4x2 {
        self.each(F64x4::neg)
    }
    #[inline(always)]
    fn copysign(self, b: F64x4x2) -> F64x4x2 {
        self.with(b, F64x4::copysign)
    }
    #[inline(always)]
    fn blend(self, b: F64x4x2, m: Mask4x2) -> F64x4x2 {
        let ((a0, a1), (b0, b1), (m0, m1)) = (self.halves(), b.halves(), m.halves());
        F64x4x2::of(a0.blend(b0, m0), a1.blend(b1, m1))
    }
    pair_compares!();
}

/// One value of each core's field, loaded (a loop, not a closure: see [`next_inputs`]).
macro_rules! each {
    ($cores:expr, $($field:tt)+) => {{
        let mut a = [0.0; W];
        for l in 0..W {
            a[l] = $cores[l].$($field)+;
        }
        V::load(a)
    }};
}

/// A lane mask of the cores for which `f` holds.
#[inline(always)]
unsafe fn lane_mask<const W: usize, V: Pack<W>>(cores: &[Core; W], f: impl Fn(&Core) -> bool) -> V::Mask {
    let mut bits = 0;
    for (l, core) in cores.iter().enumerate() {
        bits |= u32::from(f(core)) << l;
    }
    unsafe { V::mask(bits) }
}

/// All `W` lanes.
#[inline(always)]
unsafe fn all_lanes<const W: usize, V: Pack<W>>() -> V::Mask {
    unsafe { V::mask((1 << W) - 1) }
}

/// `(4 q - q_prev) / 3` as `super::bdf2_history` computes it.
#[inline(always)]
unsafe fn bdf2_history<const W: usize, V: Pack<W>>(q: V, q_prev: V) -> V {
    unsafe { (V::splat(4.0) * q - q_prev) * V::splat(ONE_THIRD) }
}

/// The BDF2 states of the lanes (`super::LaneState`).
#[derive(Clone, Copy)]
struct State<V> {
    x: V,
    x_prev: V,
    y: V,
    y_prev: V,
    p: V,
    p_prev: V,
    v: V,
    force: V,
    t: V,
}

impl<V> State<V> {
    #[inline(always)]
    unsafe fn of<const W: usize>(cores: &[Core; W]) -> State<V>
    where
        V: Pack<W>,
    {
        unsafe {
            State {
                x: each!(cores, x),
                x_prev: each!(cores, x_prev),
                y: each!(cores, y),
                y_prev: each!(cores, y_prev),
                p: each!(cores, p),
                p_prev: each!(cores, p_prev),
                v: each!(cores, v),
                force: each!(cores, force),
                t: each!(cores, t),
            }
        }
    }

    /// Commit a step to `(x, y, p)` with speed `v` and force `force` (`Core::commit_hist`'s
    /// book-keeping, with `Core::step`'s time), and record the forces where it ends on a sample.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn commit<const W: usize>(&mut self, run: &mut Run, x: V, y: V, p: V, v: V, force: V)
    where
        V: Pack<W>,
    {
        (self.x_prev, self.y_prev, self.p_prev) = (self.x, self.y, self.p);
        (self.x, self.y, self.p, self.v, self.force) = (x, y, p, v, force);
        self.t = self.t + unsafe { V::splat(run.h) };
        if run.clock.tick_recorded() {
            for (out, value) in run.forces.iter_mut().zip(force.store()) {
                out.push(value);
            }
        }
    }

    #[inline(always)]
    fn write_back<const W: usize>(&self, cores: &mut [Core; W])
    where
        V: Pack<W>,
    {
        let (x, x_prev, y, y_prev) = (self.x.store(), self.x_prev.store(), self.y.store(), self.y_prev.store());
        let (p, p_prev, v) = (self.p.store(), self.p_prev.store(), self.v.store());
        let (force, t) = (self.force.store(), self.t.store());
        for (l, c) in cores.iter_mut().enumerate() {
            (c.x, c.x_prev, c.y, c.y_prev) = (x[l], x_prev[l], y[l], y_prev[l]);
            (c.p, c.p_prev, c.v, c.force, c.t) = (p[l], p_prev[l], v[l], force[l], t[l]);
        }
    }
}

/// The engaged step's constants of the lanes: `super::engaged_step`'s and those of the
/// separation test on face `side` (`engaged`: the lanes in contact).
#[derive(Clone, Copy)]
struct Engaging<V, M> {
    k: V,
    c: V,
    fm: V,
    neg_fm: V,
    friction: V,
    bh: V,
    bhk: V,
    inv_bh: V,
    side: V,
    engaged: M,
}

/// One step of the lanes: motor side, flywheel, momentum, speed and force.
type Step<V> = (V, V, V, V, V);

/// `super::engaged_step` of the lanes from their histories `hx`, `hp` and spring forces
/// `drive = k (S - hx)`, with the engaged reciprocal `inv_a`; then `Core::contact_force` and
/// `super::separates` on the engaged lanes: `(x, v, force, n1, separates)`.
#[inline(always)]
unsafe fn engaged_step<const W: usize, V: Pack<W>>(
    e: &Engaging<V, V::Mask>,
    hx: V,
    hp: V,
    drive: V,
    inv_a: V,
) -> (V, V, V, V, V::Mask) {
    let zero = unsafe { V::splat(0.0) };
    let r = hp * e.inv_bh + drive;
    let stuck = r.abs().le(e.friction);
    let slip = (r - e.friction.copysign(r)) * inv_a;
    let v = slip.blend(zero, stuck);
    let force = drive - e.bhk * v;
    let moving_friction = e.fm.copysign(v).blend(zero, v.eq(zero));
    let n1 = force - e.c * v - moving_friction;
    let x = hx + e.bh * v;
    let sticks_apart = (e.side * force).lt(e.neg_fm);
    let pulls_apart = (e.side * n1).lt(zero);
    let separates = e.engaged & stuck.pick(sticks_apart, pulls_apart);
    (x, v, force, n1, separates)
}

/// The gap step's constants of the lanes (`super::coast_step`): the motor's friction and
/// reciprocal `inv_a`, the half-gap, `bh`, `bh k` and the flywheel's friction impulse `bh f_w`.
#[derive(Clone, Copy)]
struct Coasting<V> {
    fm: V,
    delta: V,
    bh: V,
    bhk: V,
    lim: V,
    inv_a: V,
}

/// `super::coast_step` of the lanes from their histories and spring forces `drive`, with the
/// flywheel's `1 / b` and the lanes with inertia: `(x, y, p, v, force)` and the lanes that
/// reach a face.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn coast_step<const W: usize, V: Pack<W>>(
    g: &Coasting<V>,
    hx: V,
    hy: V,
    hp: V,
    drive: V,
    inv_b: V,
    inertia: V::Mask,
) -> (Step<V>, V::Mask) {
    let zero = unsafe { V::splat(0.0) };
    let motor_stuck = drive.abs().le(g.fm);
    let slip = (drive - g.fm.copysign(drive)) * g.inv_a;
    let w = slip.blend(zero, motor_stuck);
    let flywheel_stuck = hp.abs().le(g.lim);
    let p = (hp - g.lim.copysign(hp)).blend(zero, flywheel_stuck);
    let v = zero.blend(p * inv_b, inertia);
    let x = hx + g.bh * w;
    let y = hy + g.bh * v;
    let contact = (x - y).abs().gt(g.delta);
    ((x, y, p, v, drive - g.bhk * w), contact)
}

/// The lanes' inputs at the end of the next step.
#[inline(always)]
unsafe fn next_inputs<const W: usize, V: Pack<W>>(run: &Run) -> V {
    unsafe {
        if run.shared {
            V::splat(run.clock.input(run.inputs[0]))
        } else {
            // A loop: through `std::array::from_fn` the closure was a call of its own in the
            // lanes' loop (not inlined into the packed code), 2 % of a campaign fit's CPU.
            let mut a = [0.0; W];
            for (value, input) in a.iter_mut().zip(run.inputs) {
                *value = run.clock.input(input);
            }
            V::load(a)
        }
    }
}

/// `StepMatrix::new`'s engaged reciprocal for the inertia `b1` (`bh` the regular step's).
#[inline(always)]
unsafe fn engaged_reciprocal<const W: usize, V: Pack<W>>(e: &Engaging<V, V::Mask>, b1: V, bh: V) -> V {
    unsafe { V::splat(1.0) / (b1 * e.inv_bh + e.c + bh * e.k) }
}

/// The step of lanes in different modes: each lane's values of its own mode, the coupled
/// step's `(x, v, force, separates)` or the gap step's `(x, y, p, v, force)` and contacts
/// (lanes in the gap: `in_gap`), with the coupled lanes' flywheel at `x - offset` and momentum
/// `b v`; and the lanes that meet their own mode's event.
#[inline(always)]
#[allow(clippy::type_complexity)]
fn blend_modes<const W: usize, V: Pack<W>>(
    in_gap: V::Mask,
    offset: V,
    b: V,
    (xe, ve, fe, separates): (V, V, V, V::Mask),
    ((xg, yg, pg, vg, fg), reaches): (Step<V>, V::Mask),
) -> (V::Mask, Step<V>) {
    let event = in_gap.andnot(separates) | (in_gap & reaches);
    let step = (
        xe.blend(xg, in_gap),
        (xe - offset).blend(yg, in_gap),
        (b * ve).blend(pg, in_gap),
        ve.blend(vg, in_gap),
        fe.blend(fg, in_gap),
    );
    (event, step)
}

/// [`blend_modes`]' step, `None` where a lane meets its own mode's event.
#[inline(always)]
fn own_modes<const W: usize, V: Pack<W>>(
    in_gap: V::Mask,
    offset: V,
    b: V,
    engaged: (V, V, V, V::Mask),
    coasting: (Step<V>, V::Mask),
) -> Option<Step<V>> {
    let (event, step) = blend_modes(in_gap, offset, b, engaged, coasting);
    if event.bits() != 0 { None } else { Some(step) }
}

/// The constants of constant flywheels that no event changes ([`constant_lanes`]), with
/// those of the regular step of both schemes: backward Euler (the step after an event, and
/// the first) and BDF2, as `Core::regular_matrix` makes them for `h`, `b` and `c`.
struct Flywheels<V, M> {
    k: V,
    c: V,
    fm: V,
    fw: V,
    delta: V,
    b: V,
    inertia: M,
    inv_b: V,
    /// `bh`, `1 / bh`, the engaged reciprocal and the gap's motor reciprocal: backward Euler, BDF2.
    schemes: [[V; 4]; 2],
}

/// The constants of the lanes' next steps, each lane's scheme and face given.
struct StepConstants<V, M> {
    e: Engaging<V, M>,
    g: Coasting<V>,
    /// The engaged reciprocal.
    inv_a: V,
    /// The flywheel's place behind the motor side where engaged (`side * delta`).
    offset: V,
}

impl<V: Copy, M: Copy> Flywheels<V, M> {
    #[inline(always)]
    unsafe fn of<const W: usize>(cores: &[Core; W], h: f64) -> Flywheels<V, M>
    where
        V: Pack<W, Mask = M>,
    {
        unsafe {
            let b: V = each!(cores, b);
            Flywheels {
                k: each!(cores, k),
                c: each!(cores, c),
                fm: each!(cores, fm),
                fw: each!(cores, fw),
                delta: each!(cores, delta),
                b,
                inertia: b.gt(V::splat(0.0)),
                inv_b: V::splat(1.0) / b,
                schemes: [Self::scheme(cores, h, 1.0), Self::scheme(cores, h, 2.0 / 3.0)],
            }
        }
    }

    /// `bh`, `1 / bh`, the engaged and the gap's motor reciprocals of the regular step `h` of
    /// scheme `beta` (`StepMatrix::new`).
    #[inline(always)]
    unsafe fn scheme<const W: usize>(cores: &[Core; W], h: f64, beta: f64) -> [V; 4]
    where
        V: Pack<W, Mask = M>,
    {
        let m: [StepMatrix; W] = std::array::from_fn(|l| StepMatrix::new(h, beta, cores[l].b, cores[l].c, cores[l].k));
        unsafe { [each!(m, bh), each!(m, inv_bh), each!(m, inv_a_engaged), each!(m, inv_a_coast)] }
    }

    /// The step's constants for lanes on BDF2 where `bdf2`, else on backward Euler, engaged on
    /// faces `side` (0 in the gap or without backlash).
    #[inline(always)]
    unsafe fn step<const W: usize>(&self, bdf2: M, side: V) -> StepConstants<V, M>
    where
        V: Pack<W, Mask = M>,
    {
        let [be, bd] = &self.schemes;
        let bh = be[0].blend(bd[0], bdf2);
        let bhk = bh * self.k;
        StepConstants {
            e: Engaging {
                k: self.k,
                c: self.c,
                fm: self.fm,
                neg_fm: self.fm.neg(),
                friction: self.fm + self.fw,
                bh,
                bhk,
                inv_bh: be[1].blend(bd[1], bdf2),
                side,
                engaged: side.ne(unsafe { V::splat(0.0) }),
            },
            g: Coasting { fm: self.fm, delta: self.delta, bh, bhk, lim: bh * self.fw, inv_a: be[3].blend(bd[3], bdf2) },
            inv_a: be[2].blend(bd[2], bdf2),
            offset: side * self.delta,
        }
    }
}

/// Coupled BDF2 steps of the lanes (all engaged or without backlash) while none separates:
/// the contact forces of the last step taken.
#[inline(always)]
unsafe fn coupled_run<const W: usize, V: Pack<W>>(
    state: &mut State<V>,
    run: &mut Run,
    s: &StepConstants<V, V::Mask>,
    b: V,
) -> Option<V> {
    unsafe {
        let mut st = *state;
        let mut contact = None;
        let n = run.inputs[0].len();
        while run.clock.i < n {
            let hx = bdf2_history(st.x, st.x_prev);
            let hp = bdf2_history(st.p, st.p_prev);
            let drive = s.e.k * (next_inputs::<W, V>(run) - hx);
            let (x, v, force, n1, separates) = engaged_step(&s.e, hx, hp, drive, s.inv_a);
            if separates.bits() != 0 {
                break;
            }
            st.commit(run, x, x - s.offset, b * v, v, force);
            contact = Some(n1);
        }
        *state = st;
        contact
    }
}

/// Gap BDF2 steps of the lanes while none reaches a face.
#[inline(always)]
unsafe fn gap_run<const W: usize, V: Pack<W>>(
    state: &mut State<V>,
    run: &mut Run,
    s: &StepConstants<V, V::Mask>,
    fly: &Flywheels<V, V::Mask>,
) {
    unsafe {
        let mut st = *state;
        let n = run.inputs[0].len();
        while run.clock.i < n {
            let hx = bdf2_history(st.x, st.x_prev);
            let hy = bdf2_history(st.y, st.y_prev);
            let hp = bdf2_history(st.p, st.p_prev);
            let drive = fly.k * (next_inputs::<W, V>(run) - hx);
            let ((x, y, p, v, force), contact) = coast_step(&s.g, hx, hy, hp, drive, fly.inv_b, fly.inertia);
            if contact.bits() != 0 {
                break;
            }
            st.commit(run, x, y, p, v, force);
        }
        *state = st;
    }
}

/// BDF2 steps of the lanes, some coupled and the others in the gap (`in_gap`), while none
/// meets its own mode's event: each lane's step taken both ways, its own mode's kept. The
/// contact forces of the last step taken.
#[inline(always)]
unsafe fn mixed_run<const W: usize, V: Pack<W>>(
    state: &mut State<V>,
    run: &mut Run,
    s: &StepConstants<V, V::Mask>,
    fly: &Flywheels<V, V::Mask>,
    in_gap: V::Mask,
) -> Option<V> {
    unsafe {
        let mut st = *state;
        let mut contact = None;
        let n = run.inputs[0].len();
        while run.clock.i < n {
            let hx = bdf2_history(st.x, st.x_prev);
            let hy = bdf2_history(st.y, st.y_prev);
            let hp = bdf2_history(st.p, st.p_prev);
            let drive = fly.k * (next_inputs::<W, V>(run) - hx);
            let (xe, ve, fe, n1, separates) = engaged_step(&s.e, hx, hp, drive, s.inv_a);
            let coasting = coast_step(&s.g, hx, hy, hp, drive, fly.inv_b, fly.inertia);
            let Some((x, y, p, v, force)) = own_modes(in_gap, s.offset, fly.b, (xe, ve, fe, separates), coasting)
            else {
                break;
            };
            st.commit(run, x, y, p, v, force);
            contact = Some(n1);
        }
        *state = st;
        contact
    }
}

/// The runs between events of a width, each a function of its own compiled for the width's
/// instruction set. (Inlined into [`constant_lanes`], eight lanes of the CF device at 2 and
/// 10 Hz took 1.6 ns a step against 1.3; four at 0.1 Hz, 2.7 against 3.0: micro bench.)
trait Runs<const W: usize>: Pack<W> {
    /// [`coupled_run`].
    unsafe fn coupled(
        state: &mut State<Self>,
        run: &mut Run,
        s: &StepConstants<Self, Self::Mask>,
        b: Self,
    ) -> Option<Self>;
    /// [`gap_run`].
    unsafe fn gap(
        state: &mut State<Self>,
        run: &mut Run,
        s: &StepConstants<Self, Self::Mask>,
        fly: &Flywheels<Self, Self::Mask>,
    );
    /// [`mixed_run`].
    unsafe fn mixed(
        state: &mut State<Self>,
        run: &mut Run,
        s: &StepConstants<Self, Self::Mask>,
        fly: &Flywheels<Self, Self::Mask>,
        in_gap: Self::Mask,
    ) -> Option<Self>;
}

/// `super::run_lanes` for constant flywheels without warm-up, to the end of the run, in packed
/// registers: the same numbers as `Core::step` on each core. The lanes run side by side all
/// coupled, all in the gap or in different modes ([`coupled_run`], [`gap_run`],
/// [`mixed_run`]) while they are on BDF2 and none meets an event; a step where some lane is
/// on backward Euler (the first, and the one after an event) is taken with each lane's own
/// scheme's history and reciprocals, and a lane's event step alone through `Core::step`, the
/// other lanes' steps kept.
#[inline(always)]
unsafe fn constant_lanes<const W: usize, V: Runs<W>>(cores: &mut [Core; W], mut run: Run) {
    unsafe {
        let fly = Flywheels::<V, V::Mask>::of(cores, run.h);
        let mut st = State::<V>::of(cores);
        let mut bdf2 = lane_mask::<W, V>(cores, |c| c.hist);
        let mut in_gap = lane_mask::<W, V>(cores, |c| matches!(c.mode, Mode::Gap));
        let mut side: V = each!(cores, face());
        let all = all_lanes::<W, V>().bits();
        // The contact forces of the lanes whose last step was taken here engaged (`fresh`);
        // the others' are in their cores (`Core::n_last`).
        let mut contact = V::splat(0.0);
        let mut fresh = 0;
        let n = run.inputs[0].len();
        while run.clock.i < n {
            let s = fly.step(bdf2, side);
            let engaged = s.e.engaged.bits();
            if bdf2.bits() == all {
                let last = match in_gap.bits() {
                    0 => V::coupled(&mut st, &mut run, &s, fly.b),
                    bits if bits == all => {
                        V::gap(&mut st, &mut run, &s, &fly);
                        None
                    }
                    _ => V::mixed(&mut st, &mut run, &s, &fly, in_gap),
                };
                if let Some(n1) = last {
                    (contact, fresh) = (n1, engaged);
                }
                if run.clock.i >= n {
                    break;
                }
            }
            // A step with a lane on backward Euler, or one where a lane meets its event.
            let hx = st.x.blend(bdf2_history(st.x, st.x_prev), bdf2);
            let hy = st.y.blend(bdf2_history(st.y, st.y_prev), bdf2);
            let hp = st.p.blend(bdf2_history(st.p, st.p_prev), bdf2);
            let s1 = next_inputs::<W, V>(&run);
            let drive = fly.k * (s1 - hx);
            let (xe, ve, fe, n1, separates) = engaged_step(&s.e, hx, hp, drive, s.inv_a);
            let coasting = coast_step(&s.g, hx, hy, hp, drive, fly.inv_b, fly.inertia);
            let (event, (x, y, p, v, force)) = blend_modes(in_gap, s.offset, fly.b, (xe, ve, fe, separates), coasting);
            let event = event.bits();
            if event == 0 {
                st.commit(&mut run, x, y, p, v, force);
                bdf2 = all_lanes::<W, V>();
                (contact, fresh) = (n1, engaged);
                continue;
            }
            // The lanes without an event take the step found; those with one, `Core::step`.
            st.write_back(cores);
            let (x, y, p, v, force, n1, s1) =
                (x.store(), y.store(), p.store(), v.store(), force.store(), n1.store(), s1.store());
            let mut last_contact = contact.store();
            let on_bdf2 = bdf2.bits();
            for (l, core) in cores.iter_mut().enumerate() {
                let bit = 1 << l;
                core.hist = on_bdf2 & bit != 0;
                if event & bit != 0 {
                    if fresh & engaged & bit != 0 {
                        core.n_last = Some(last_contact[l]);
                    }
                    fresh &= !bit;
                    core.step(run.h, s1[l]);
                } else {
                    core.commit_hist(x[l], y[l], p[l], true);
                    (core.v, core.force, core.t) = (v[l], force[l], core.t + run.h);
                    if engaged & bit != 0 {
                        last_contact[l] = n1[l];
                        fresh |= bit;
                    }
                }
            }
            if run.clock.tick_recorded() {
                for (out, core) in run.forces.iter_mut().zip(cores.iter()) {
                    out.push(core.force);
                }
            }
            st = State::of(cores);
            bdf2 = lane_mask::<W, V>(cores, |c| c.hist);
            in_gap = lane_mask::<W, V>(cores, |c| matches!(c.mode, Mode::Gap));
            side = each!(cores, face());
            contact = V::load(last_contact);
        }
        st.write_back(cores);
        let (on_bdf2, last_contact) = (bdf2.bits(), contact.store());
        let engaged = side.ne(V::splat(0.0)).bits();
        for (l, core) in cores.iter_mut().enumerate() {
            core.hist = on_bdf2 & (1 << l) != 0;
            if fresh & engaged & (1 << l) != 0 {
                core.n_last = Some(last_contact[l]);
            }
        }
    }
}

/// The sliders' state of the lanes (`super::Sliders`).
#[derive(Clone, Copy)]
struct SliderState<V, M> {
    gamma: V,
    rate: V,
    gamma_prev: V,
    rate_prev: V,
    omega_prev: V,
    h_prev: V,
    hist: M,
}

/// [`super::slider_lanes`] in packed registers: `Sliders::step`'s arithmetic with its branches
/// as lane masks (the BDF2 or backward-Euler start, the stops), then the reciprocals of the new
/// inertia's step and the coupled or gap step of [`coupled_run`] or [`gap_run`]; with `MIXED`
/// ([`super::mixed_slider_lanes`]) both, blended by the lanes in the gap as in [`mixed_run`].
#[inline(always)]
unsafe fn slider_lanes<const W: usize, V: Pack<W>, const COUPLED: bool, const MIXED: bool>(
    cores: &mut [Core; W],
    mut run: Run,
) {
    unsafe {
        let sl: [super::Sliders; W] =
            std::array::from_fn(|l| cores[l].sliders.expect("`super::slider_lanes` checked the sliders"));
        let (m, ks, cs): (V, V, V) = (each!(sl, m), each!(sl, ks), each!(sl, cs));
        let ks_rest = ks * each!(sl, rest);
        let (gmin, gmax, j0, mass_total): (V, V, V, V) =
            (each!(sl, gmin), each!(sl, gmax), each!(sl, j0), each!(sl, mass_total));
        let mut hist_bits = 0;
        for (l, s) in sl.iter().enumerate() {
            hist_bits |= u32::from(s.hist) << l;
        }
        let mut slider = SliderState {
            gamma: each!(sl, gamma),
            rate: each!(sl, rate),
            gamma_prev: each!(sl, gamma_prev),
            rate_prev: each!(sl, rate_prev),
            omega_prev: each!(sl, omega_prev),
            h_prev: each!(sl, h_prev),
            hist: V::mask(hist_bits),
        };
        let g_ratio: V = each!(cores, g_ratio);
        // The BDF2 step's constants: `bh`, `1 / bh` and the gap's motor reciprocal do not
        // depend on the inertia (the engaged reciprocal is made for each step's, below).
        let bdf2 = all_lanes::<W, V>();
        let StepConstants { e, g: gap, offset, .. } =
            Flywheels::<V, V::Mask>::of(cores, run.h).step(bdf2, each!(cores, face()));
        let bh = e.bh;
        let h = V::splat(run.h);
        let h_tolerance = V::splat(1e-9 * run.h);
        let beta_bdf2 = V::splat(2.0 * run.h * ONE_THIRD);
        let in_gap = lane_mask::<W, V>(cores, |c| matches!(c.mode, Mode::Gap));
        let zero = V::splat(0.0);
        let one = V::splat(1.0);
        let mut st = State::<V>::of(cores);
        let mut contact = None;
        let mut taken = false;
        let n = run.inputs[0].len();
        while run.clock.i < n {
            // `Sliders::step` with the flywheel speed at the start of the step.
            let omega = g_ratio * st.v;
            let uniform = slider.hist & (h - slider.h_prev).abs().le(h_tolerance);
            let beta = h.blend(beta_bdf2, uniform);
            let hist_gamma = slider.gamma.blend(bdf2_history(slider.gamma, slider.gamma_prev), uniform);
            let hist_rate = slider.rate.blend(bdf2_history(slider.rate, slider.rate_prev), uniform);
            let extrapolated = V::splat(2.0) * omega - slider.omega_prev;
            let w = omega.blend(extrapolated, uniform);
            let stiff = m * w * w - ks;
            let den = (m + beta * cs - beta * beta * stiff).max(V::splat(1e-12));
            let u = (m * hist_rate + beta * (stiff * hist_gamma + ks_rest)) / den;
            let g = hist_gamma + beta * u;
            let at_inner = g.le(gmin);
            let at_outer = at_inner.andnot(g.ge(gmax));
            let g = g.blend(gmin, at_inner).blend(gmax, at_outer);
            let inward = at_inner & u.lt(zero);
            let outward = at_outer & u.gt(zero);
            let u = u.blend(zero, inward | outward);
            let stopped = at_inner | at_outer;
            // The step's reciprocals for the new inertia (`StepMatrix::new`).
            let b1 = (j0 + mass_total * g * g) * g_ratio * g_ratio;
            let hx = bdf2_history(st.x, st.x_prev);
            let hp = bdf2_history(st.p, st.p_prev);
            let drive = e.k * (next_inputs::<W, V>(&run) - hx);
            let (x, y, p, v, force) = if MIXED {
                let (xe, ve, fe, n1, separates) = engaged_step(&e, hx, hp, drive, engaged_reciprocal(&e, b1, bh));
                let hy = bdf2_history(st.y, st.y_prev);
                let inertia = b1.gt(zero);
                let coasting = coast_step(&gap, hx, hy, hp, drive, one / b1, inertia);
                let Some(step) = own_modes(in_gap, offset, b1, (xe, ve, fe, separates), coasting) else {
                    break;
                };
                contact = Some(n1);
                step
            } else if COUPLED {
                let (x, v, force, n1, separates) = engaged_step(&e, hx, hp, drive, engaged_reciprocal(&e, b1, bh));
                if separates.bits() != 0 {
                    break;
                }
                contact = Some(n1);
                (x, x - offset, b1 * v, v, force)
            } else {
                let hy = bdf2_history(st.y, st.y_prev);
                let inertia = b1.gt(zero);
                let (step, contact) = coast_step(&gap, hx, hy, hp, drive, one / b1, inertia);
                if contact.bits() != 0 {
                    break;
                }
                step
            };
            slider = SliderState {
                gamma: g,
                rate: u,
                gamma_prev: slider.gamma,
                rate_prev: slider.rate,
                omega_prev: omega,
                h_prev: h,
                hist: stopped.andnot(all_lanes::<W, V>()),
            };
            st.commit(&mut run, x, y, p, v, force);
            taken = true;
        }
        if taken {
            st.write_back(cores);
            let [gamma, rate, gamma_prev, rate_prev, omega_prev, h_prev] =
                [slider.gamma, slider.rate, slider.gamma_prev, slider.rate_prev, slider.omega_prev, slider.h_prev]
                    .map(|r| r.store());
            let hist = slider.hist.bits();
            for (l, core) in cores.iter_mut().enumerate() {
                if let Some(s) = core.sliders.as_mut() {
                    (s.gamma, s.rate, s.gamma_prev, s.rate_prev) = (gamma[l], rate[l], gamma_prev[l], rate_prev[l]);
                    (s.omega_prev, s.h_prev, s.hist) = (omega_prev[l], h_prev[l], hist & (1 << l) != 0);
                }
            }
        }
        if let Some(n1) = contact {
            for (core, n) in cores.iter_mut().zip(n1.store()) {
                if matches!(core.mode, Mode::Engaged(_)) {
                    core.n_last = Some(n);
                }
            }
        }
    }
}

/// The entry points and runs of one width, compiled for its instruction set.
macro_rules! entry_points {
    ($feature:literal, $w:literal, $pack:ty, $constant:ident, $sliders:ident) => {
        // SAFETY of the three: the callers (`constant_lanes`, run by `constant`) checked that
        // the processor has the instruction set.
        impl Runs<$w> for $pack {
            #[target_feature(enable = $feature)]
            #[inline(never)]
            unsafe fn coupled(
                state: &mut State<Self>,
                run: &mut Run,
                s: &StepConstants<Self, Self::Mask>,
                b: Self,
            ) -> Option<Self> {
                unsafe { coupled_run(state, run, s, b) }
            }

            #[target_feature(enable = $feature)]
            #[inline(never)]
            unsafe fn gap(
                state: &mut State<Self>,
                run: &mut Run,
                s: &StepConstants<Self, Self::Mask>,
                fly: &Flywheels<Self, Self::Mask>,
            ) {
                unsafe { gap_run(state, run, s, fly) }
            }

            #[target_feature(enable = $feature)]
            #[inline(never)]
            unsafe fn mixed(
                state: &mut State<Self>,
                run: &mut Run,
                s: &StepConstants<Self, Self::Mask>,
                fly: &Flywheels<Self, Self::Mask>,
                in_gap: Self::Mask,
            ) -> Option<Self> {
                unsafe { mixed_run(state, run, s, fly, in_gap) }
            }
        }

        #[target_feature(enable = $feature)]
        fn $constant(cores: &mut [Core; $w], run: Run) {
            // SAFETY: the helpers need the instruction set this function is compiled for (its
            // caller, `constant`, checked that the processor has it).
            unsafe { constant_lanes::<$w, $pack>(cores, run) }
        }

        #[target_feature(enable = $feature)]
        fn $sliders<const COUPLED: bool, const MIXED: bool>(cores: &mut [Core; $w], run: Run) {
            // SAFETY: as the constant lanes'.
            unsafe { slider_lanes::<$w, $pack, COUPLED, MIXED>(cores, run) }
        }
    };
}

entry_points!("avx2", 4, F64x4, constant_avx2, sliders_avx2);
entry_points!("avx512f", 8, F64x8, constant_avx512, sliders_avx512);
entry_points!("avx2", 8, F64x4x2, constant_avx2x2, sliders_avx2x2);

/// `N` cores of constant flywheels without warm-up run to the end in packed registers, where
/// there are four or eight and the processor has AVX2 (eight in an AVX-512 register where it
/// has one and `run.avx512`); false (nothing done) elsewhere.
pub(super) fn constant<const N: usize>(cores: &mut [Core; N], run: Run) -> bool {
    if !supported(N) {
        return false;
    }
    let cores: &mut [Core] = cores;
    if let Ok(four) = <&mut [Core; 4]>::try_from(&mut *cores) {
        // SAFETY: `supported` found the processor has AVX2.
        unsafe { constant_avx2(four, run) };
    } else if let Ok(eight) = <&mut [Core; 8]>::try_from(cores) {
        if run.avx512 && avx512() {
            // SAFETY: the processor has AVX-512.
            unsafe { constant_avx512(eight, run) };
        } else {
            // SAFETY: `supported` found the processor has AVX2.
            unsafe { constant_avx2x2(eight, run) };
        }
    }
    true
}

/// `N` cores of free VMI flywheels stepped in packed registers while none meets an event (all
/// coupled with `COUPLED`, all in the gap without; each in its own mode with `MIXED`), where
/// [`constant`] would run them; false (no step taken) elsewhere.
pub(super) fn sliders<const N: usize, const COUPLED: bool, const MIXED: bool>(cores: &mut [Core; N], run: Run) -> bool {
    if !supported(N) {
        return false;
    }
    let cores: &mut [Core] = cores;
    if let Ok(four) = <&mut [Core; 4]>::try_from(&mut *cores) {
        // SAFETY: `supported` found the processor has AVX2.
        unsafe { sliders_avx2::<COUPLED, MIXED>(four, run) };
    } else if let Ok(eight) = <&mut [Core; 8]>::try_from(cores) {
        if run.avx512 && avx512() {
            // SAFETY: the processor has AVX-512.
            unsafe { sliders_avx512::<COUPLED, MIXED>(eight, run) };
        } else {
            // SAFETY: `supported` found the processor has AVX2.
            unsafe { sliders_avx2x2::<COUPLED, MIXED>(eight, run) };
        }
    }
    true
}
