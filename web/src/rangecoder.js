// The adaptive binary range decoder of splatpress/codec/rangecoder.py (LZMA's range coder with 16-bit
// probabilities and a Krichevsky–Trofimov start; docs/format.md, "Context-coded streams").
//
// The state is two numbers below 2^32 kept as doubles: bound = (range >>> 16) · p is below 2^32, so every step is
// exact; the only 32-bit operators are >>> (unsigned) and & 0xffffff, which keeps low bits whatever the sign.

export const PROB_BITS = 16;
export const ONE = 1 << PROB_BITS;
export const HALF = ONE >>> 1;
const TOP = 2 ** 24;
const TWO32 = 2 ** 32;
export const ADAPT_LIMIT = 30;
export const RATES = Int32Array.from({ length: ADAPT_LIMIT + 1 }, (_, n) => Math.floor(ONE / (n + 2)));

/** `count` fresh models: probabilities of a 0 bit at ½ (units of 2^-16), no bits seen. */
export function newModels(count) {
  return { probs: new Int32Array(count).fill(HALF), counts: new Uint8Array(count) };
}

export class RangeDecoder {
  /** Starts on `frame` (a Uint8Array) with `models` (newModels): five bytes into `code`; bytes past the end read
   * as 0. */
  constructor(frame, models) {
    this.frame = frame;
    this.probs = models.probs;
    this.counts = models.counts;
    this.pos = 0;
    this.code = 0;
    this.range = TWO32 - 1;
    for (let k = 0; k < 5; k++) this.code = (this.code & 0xffffff) * 256 + this.next();
  }

  next() {
    const pos = this.pos++;
    return pos < this.frame.length ? this.frame[pos] : 0;
  }

  /** The next bit, coded with model `m`, which adapts as the encoder's did. */
  bit(m) {
    const probs = this.probs;
    const counts = this.counts;
    const p = probs[m];
    const bound = (this.range >>> 16) * p;
    let bit;
    const n = counts[m];
    if (this.code < bound) {
      this.range = bound;
      probs[m] = p + (((ONE - p) * RATES[n]) >> PROB_BITS);
      bit = 0;
    } else {
      this.code -= bound;
      this.range -= bound;
      probs[m] = p - ((p * RATES[n]) >> PROB_BITS);
      bit = 1;
    }
    if (n < ADAPT_LIMIT) counts[m] = n + 1;
    while (this.range < TOP) {
      this.range *= 256;
      this.code = (this.code & 0xffffff) * 256 + this.next(); // the low 24 bits, shifted: below 2^32
    }
    return bit;
  }

  /** Whether the decoder needed bytes past the frame's end (a truncated or forged frame). */
  pastEnd(slack = 0) {
    return this.pos > this.frame.length + slack;
  }
}
