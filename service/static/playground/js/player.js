// Playback of one run's frames in real time (one frame per control step) while they may still be arriving:
// play/pause, scrub; `onShow(frame, index)` draws a frame.

export class Player {
  constructor({ play, scrub, step }, controlDt, onShow) {
    Object.assign(this, { playButton: play, scrub, stepLabel: step, controlDt, onShow });
    this.run = null;
    this.index = 0;
    this.playing = false;
    this.clock = 0; // ms timestamp of the last frame shown while playing
    play.addEventListener("click", () => this.toggle());
    scrub.addEventListener("input", () => {
      this.playing = false;
      this.show(Number(scrub.value));
    });
    requestAnimationFrame((now) => this.tick(now));
  }

  load(run) {
    this.run = run;
    this.index = 0;
    this.playing = true;
    this.clock = performance.now();
    this.playButton.disabled = false;
    this.scrub.disabled = false;
    this.arrived();
    if (run.frames.length) this.show(0);
  }

  // More frames of the current run are in: the scrub bar grows.
  arrived() {
    const last = Math.max(this.run.frames.length - 1, 0);
    this.scrub.max = String(last);
    this.label();
  }

  toggle() {
    if (!this.run) return;
    if (!this.playing && this.index >= this.run.frames.length - 1 && this.run.summary) this.index = 0; // replay
    this.playing = !this.playing;
    this.clock = performance.now();
    this.label();
  }

  show(index) {
    const frame = this.run.frames[index];
    if (!frame) return;
    this.index = index;
    this.scrub.value = String(index);
    this.onShow(frame, index);
    this.label();
  }

  label() {
    const total = this.run?.summary ? this.run.summary.steps : (this.run?.frames.length ?? 0);
    this.stepLabel.textContent = this.run ? `step ${this.index + 1} / ${total}` : "step – / –";
    this.playButton.textContent = this.playing ? "Pause" : "Play";
  }

  tick(now) {
    requestAnimationFrame((next) => this.tick(next));
    if (!this.playing || !this.run) return;
    const due = Math.floor((now - this.clock) / (1000 * this.controlDt));
    if (due < 1) return;
    const last = this.run.frames.length - 1;
    const next = Math.min(this.index + due, last);
    this.clock += due * 1000 * this.controlDt;
    if (next !== this.index) this.show(next);
    if (next === last && this.run.summary) {
      this.playing = false; // the end of a finished run; a run still streaming waits for its next frame
      this.label();
    }
  }
}
