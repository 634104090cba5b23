/** The one error the decoder throws for a bad file: a one-line message naming the file and the problem. */
export class CorruptFileError extends Error {
  constructor(message) {
    super(message);
    this.name = 'CorruptFileError';
  }
}
