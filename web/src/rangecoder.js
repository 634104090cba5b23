// The adaptive binary range decoder of splatpress/codec/rangecoder.py (LZMA's range coder with 16-bit
// probabilities and a Krichevsky–Trofimov start; docs/format.md, "Context-coded streams").
//
// The state is two numbers below 2^32, held in a Uint32Array between bits and as doubles within one: bound =
// (range >>> 16) · p is below 2^32, so every step is exact; the only 32-bit operators are >>> (unsigned) and
// & 0xffffff, which keeps the low bits whatever the sign.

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
   * as 0. The code and the range live in a Uint32Array (exact: every value below 2^32, unboxed). */
  constructor(frame, models) {
    this.frame = frame;
    this.length = frame.length;
    this.probs = models.probs;
    this.counts = models.counts;
    this.pos = 0;
    this.state = new Uint32Array(2); // [code, range]
    let code = 0;
    for (let k = 0; k < 5; k++) code = (code & 0xffffff) * 256 + this.next();
    this.state[0] = code;
    this.state[1] = TWO32 - 1;
  }

  next() {
    const pos = this.pos++;
    return pos < this.length ? this.frame[pos] : 0;
  }

  /** The next bit, coded with model `m`, which adapts as the encoder's did. */
  bit(m) {
    const probs = this.probs;
    const counts = this.counts;
    const state = this.state;
    const p = probs[m];
    const n = counts[m];
    let code = state[0];
    let range = state[1];
    const bound = (range >>> 16) * p;
    let bit;
    if (code < bound) {
      range = bound;
      probs[m] = p + (((ONE - p) * RATES[n]) >> PROB_BITS);
      bit = 0;
    } else {
      code -= bound;
      range -= bound;
      probs[m] = p - ((p * RATES[n]) >> PROB_BITS);
      bit = 1;
    }
    if (n < ADAPT_LIMIT) counts[m] = n + 1;
    while (range < TOP) {
      range *= 256;
      code = (code & 0xffffff) * 256 + this.next(); // the low 24 bits, shifted: below 2^32
    }
    state[0] = code;
    state[1] = range;
    return bit;
  }

  /** Whether the decoder needed bytes past the frame's end (a truncated or forged frame). */
  pastEnd(slack = 0) {
    return this.pos > this.length + slack;
  }
}
