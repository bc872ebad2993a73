"""The script ``tng-studio bench studio`` installs in the studio's page: it times, on the page's own
clock (``performance.now()``), each camera frame received and displayed, how many pixels each
displayed frame changed, key and pointer presses, and the status line's pose changing."""

from __future__ import annotations

# Installed once in the page; all times are performance.now() milliseconds.
MONITOR_JS = r"""
([pixelDelta, motionPixels]) => {
  if (window.__tngBench) return true;
  const XPATH = "//*[normalize-space(text())='Robot camera']/following::img[1]";
  const S = {img: null, lastSrc: null, prev: null, recv: [], shown: [], changed: [], raf: [], long: [],
             lastChange: performance.now(), stillFrames: 0, trial: null};
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries()) S.long.push([e.startTime, e.duration]);
    }).observe({type: "longtask", buffered: true});
  } catch (e) { /* no long-task timing in this browser */ }
  const canvas = document.createElement("canvas");
  let ctx = null;
  const camera = () => {
    if (S.img && S.img.isConnected) return S.img;
    S.img = document.evaluate(XPATH, document, null, XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
    return S.img;
  };
  const pixels = (img) => {
    const w = img.naturalWidth, h = img.naturalHeight;
    if (!ctx || canvas.width !== w || canvas.height !== h) {
      canvas.width = w; canvas.height = h;
      ctx = canvas.getContext("2d", {willReadFrequently: true});
    }
    ctx.drawImage(img, 0, 0);
    return ctx.getImageData(0, 0, w, h).data;
  };
  const changed = (a, b) => {
    if (!a || !b || a.length !== b.length) return -1;
    let n = 0;
    for (let i = 0; i < a.length; i += 4) {
      if (Math.abs(a[i] - b[i]) > pixelDelta || Math.abs(a[i + 1] - b[i + 1]) > pixelDelta ||
          Math.abs(a[i + 2] - b[i + 2]) > pixelDelta) n++;
    }
    return n;
  };
  const statusXY = () => {
    const el = document.getElementById("tng-status");
    return el ? el.dataset.x + "," + el.dataset.y : null;
  };
  new MutationObserver((muts) => {
    const t = performance.now();
    const img = camera();
    for (const m of muts) if (m.target === img) S.recv.push(t);
  }).observe(document.body, {subtree: true, attributes: true, attributeFilter: ["src"]});
  const frame = () => {
    const t = performance.now();
    S.raf.push(t);
    S.stillFrames++;  // animation frames since the last displayed change
    if (S.raf.length > 20000) S.raf.splice(0, 10000);
    const img = camera();
    if (img && img.complete && img.naturalWidth > 0 && img.currentSrc && img.currentSrc !== S.lastSrc) {
      S.lastSrc = img.currentSrc;
      let px = null;
      try { px = pixels(img); } catch (e) { px = null; }
      const d = changed(px, S.prev);
      S.shown.push(t); S.changed.push(d);
      if (d >= motionPixels) { S.lastChange = t; S.stillFrames = 0; }
      S.prev = px;
      const tr = S.trial;
      if (tr && tr.press !== null && tr.motion === null && t > tr.press) {
        const dRef = changed(px, tr.ref);
        if (tr.seen.length < 20) tr.seen.push([Math.round(t - tr.press), dRef]);
        if (dRef >= motionPixels) { tr.motion = t; tr.motionPixels = dRef; if (tr.done) tr.done(); }
      }
    }
    const tr = S.trial;
    if (tr && tr.press !== null && tr.statusMotion === null) {
      const xy = statusXY();
      if (xy !== null && xy !== tr.statusRef) tr.statusMotion = t;
    }
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  window.addEventListener("keydown", (e) => {
    const tr = S.trial;
    if (tr && tr.kind === "key" && tr.press === null && e.key === tr.key && !e.repeat) tr.press = e.timeStamp;
  }, true);
  window.addEventListener("pointerdown", (e) => {
    const tr = S.trial;
    if (tr && tr.kind === "button" && tr.press === null && tr.button && tr.button.contains(e.target)) tr.press = e.timeStamp;
  }, true);
  const epoch = (t) => performance.timeOrigin + t;
  window.__tngBench = {
    epoch,
    now: () => performance.now(),
    frames: (since) => ({
      recv: S.recv.filter((t) => t >= since), shown: S.shown.filter((t) => t >= since),
      changed: S.changed.filter((c, i) => S.shown[i] >= since), raf: S.raf.filter((t) => t >= since),
      long: S.long.filter((e) => e[0] >= since),
    }),
    waitStill: (stillMs, timeoutMs) => new Promise((done) => {
      const start = performance.now();
      const poll = () => {
        const t = performance.now();
        // Still: no displayed change for stillMs and for at least 3 animation frames (a starved page
        // that paints once a second is not taken as still). At rest the server sends no new images
        // (the same picture is not re-sent), so this cannot wait for unchanged images.
        if (S.prev !== null && t - S.lastChange >= stillMs && S.stillFrames >= 3) return done(true);
        if (t - start > timeoutMs) return done(false);
        setTimeout(poll, 20);
      };
      poll();
    }),
    arm: (kind, key, buttonLabel) => {
      let button = null;
      if (kind === "button") {
        button = [...document.querySelectorAll("button")].find((b) => b.textContent.trim() === buttonLabel) || null;
        if (!button) return false;
      }
      S.trial = {kind, key, button, ref: S.prev, statusRef: statusXY(), press: null, motion: null,
                 motionPixels: null, statusMotion: null, seen: [], done: null};
      return S.prev !== null;
    },
    waitMotion: (timeoutMs) => new Promise((done) => {
      const tr = S.trial;
      const finish = () => {
        tr.done = null;
        done({press: tr.press, motion: tr.motion, motionPixels: tr.motionPixels, statusMotion: tr.statusMotion,
              seen: tr.seen, pressEpoch: tr.press === null ? null : epoch(tr.press)});
      };
      if (tr.motion !== null) return finish();
      tr.done = finish;
      setTimeout(() => { if (tr.done) finish(); }, timeoutMs);
    }),
    waitStatus: (timeoutMs) => new Promise((done) => {
      const tr = S.trial, start = performance.now();
      const poll = () => {
        if (tr.statusMotion !== null || performance.now() - start > timeoutMs) return done(tr.statusMotion);
        setTimeout(poll, 20);
      };
      poll();
    }),
  };
  return true;
}
"""


CANVAS_JS = """() => {
  const c = [...document.querySelectorAll("canvas")].sort((a, b) => b.width * b.height - a.width * a.height)[0];
  if (!c) return null;
  const r = c.getBoundingClientRect();
  return {css: [Math.round(r.width), Math.round(r.height)], buffer: [c.width, c.height], dpr: window.devicePixelRatio,
          shown: r.width > 0 && r.height > 0 && getComputedStyle(c).display !== "none"};
}"""
