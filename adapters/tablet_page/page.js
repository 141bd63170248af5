(function () {
  'use strict';
  /* ES5 and XMLHttpRequest only: the tablet of a NAOqi 2.5 Pepper has Android 5's old WebView.
     Every URL is relative to the page, which lives under the session's token. */
  var rep = document.getElementById('rep');
  var instruction = document.getElementById('instruction');
  var view = document.getElementById('view');
  var lost = false;
  var ended = false;

  function query(name) {
    var match = new RegExp('[?&]' + name + '=([^&#]*)').exec(window.location.search);
    return match ? decodeURIComponent(match[1]) : '';
  }

  function reconnect() {
    if (!ended) { view.src = 'stream.mjpg?t=' + new Date().getTime(); }
  }

  function end() {
    ended = true;
    view.removeAttribute('src');
    rep.textContent = '-';
    instruction.textContent = '';
  }

  function report() {
    /* Tells the server this page loaded here (coach doctor's tablet check sends a one-time probe). */
    var xhr = new XMLHttpRequest();
    xhr.open('GET', 'loaded?probe=' + encodeURIComponent(query('probe')), true);
    xhr.send();
  }

  function poll() {
    var xhr = new XMLHttpRequest();
    xhr.open('GET', 'status?t=' + new Date().getTime(), true);
    xhr.timeout = 2000;
    xhr.onload = function () {
      if (xhr.status === 410 || xhr.status === 403) { end(); return; }
      if (xhr.status !== 200) { return; }
      var s;
      try { s = JSON.parse(xhr.responseText); } catch (e) { return; }
      rep.textContent = (s.rep === null || s.rep === undefined) ? '-' : String(s.rep);
      instruction.textContent = s.instruction || '';
      if (lost) { lost = false; reconnect(); }
    };
    xhr.onerror = function () { lost = true; };
    xhr.ontimeout = function () { lost = true; };
    xhr.onloadend = function () { if (!ended) { setTimeout(poll, 500); } };
    xhr.send();
  }

  view.onerror = function () { if (!ended) { setTimeout(reconnect, 1000); } };
  report();
  poll();
})();
