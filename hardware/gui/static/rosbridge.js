// A small rosbridge v2 client: subscribe, publish, call_service, auth, and reconnection with
// back-off. Subscriptions and advertisements are replayed after each reconnection.
"use strict";

class Bridge {
  constructor(url, { token = "", level = "error", onState = () => {}, onStatus = () => {} } = {}) {
    this.url = url;
    this.level = level;
    this.token = token;
    this.onState = onState;
    this.onStatus = onStatus;
    this.subs = new Map(); // topic -> {options, callbacks}
    this.adverts = new Map(); // topic -> type
    this.pending = new Map(); // call id -> {resolve, reject, timer}
    this.nextId = 1;
    this.delay = 500; // ms, doubles up to maxDelay
    this.maxDelay = 5000;
    this.ws = null;
    this.connected = false;
    this.closedByUser = false;
    this.connect();
  }

  connect() {
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (e) {
      this.retry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.connected = true;
      this.delay = 500;
      this.send({ op: "set_level", level: this.level });
      if (this.token) this.send({ op: "auth", mac: this.token });
      for (const [topic, type] of this.adverts) this.send({ op: "advertise", topic, type });
      for (const [topic, s] of this.subs) this.send({ op: "subscribe", topic, id: "sub:" + topic, ...s.options });
      this.onState("up");
    };
    ws.onmessage = (ev) => this.receive(ev.data);
    ws.onclose = () => {
      const was = this.connected;
      this.connected = false;
      for (const [, p] of this.pending) { clearTimeout(p.timer); p.reject(new Error("connection lost")); }
      this.pending.clear();
      this.onState(was ? "lost" : "down");
      if (!this.closedByUser) this.retry();
    };
    ws.onerror = () => {}; // onclose follows
  }

  retry() {
    setTimeout(() => this.connect(), this.delay);
    this.delay = Math.min(this.delay * 2, this.maxDelay);
  }

  close() { this.closedByUser = true; if (this.ws) this.ws.close(); }

  send(obj) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) {
      this.ws.send(JSON.stringify(obj));
      return true;
    }
    return false;
  }

  receive(text) {
    let m;
    try { m = JSON.parse(text); } catch (e) { return; }
    if (m.op === "publish") {
      const s = this.subs.get(m.topic);
      if (s) for (const cb of s.callbacks) { try { cb(m.msg); } catch (e) { console.error(e); } }
    } else if (m.op === "service_response") {
      const p = this.pending.get(m.id);
      if (!p) return;
      this.pending.delete(m.id);
      clearTimeout(p.timer);
      if (m.result === false) p.reject(new Error(String(m.values))); else p.resolve(m.values);
    } else if (m.op === "status") {
      this.onStatus(m);
    }
  }

  subscribe(topic, callback, options = {}) {
    let s = this.subs.get(topic);
    if (!s) {
      s = { options, callbacks: [] };
      this.subs.set(topic, s);
      this.send({ op: "subscribe", topic, id: "sub:" + topic, ...options });
    }
    s.callbacks.push(callback);
  }

  advertise(topic, type) {
    this.adverts.set(topic, type);
    this.send({ op: "advertise", topic, type });
  }

  publish(topic, msg) { return this.send({ op: "publish", topic, msg }); }

  authenticate(token) {
    this.token = token;
    return this.send({ op: "auth", mac: token });
  }

  call(service, args = {}, timeout = 3000) {
    return new Promise((resolve, reject) => {
      const id = "call:" + this.nextId++;
      if (!this.send({ op: "call_service", service, args, id })) { reject(new Error("not connected")); return; }
      const timer = setTimeout(() => { this.pending.delete(id); reject(new Error("timeout")); }, timeout);
      this.pending.set(id, { resolve, reject, timer });
    });
  }
}

window.Bridge = Bridge;
