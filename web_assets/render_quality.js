/* Toolaware Studio: render quality adapted to software renderers (docs/studio.md, "Render quality").
 *
 * The studio injects this script at the start of the <head> of its copy of viser's index.html, so it
 * runs before viser's client script. Its <script> tag carries the server's mode in data-mode
 * ("auto", "full" or "software"; `toolaware studio --render-quality`); a `renderQuality` URL
 * parameter overrides it for one page.
 *
 * - "auto": a throwaway WebGL context reports its renderer (WEBGL_debug_renderer_info's
 *   UNMASKED_RENDERER_WEBGL, else RENDERER); SwiftShader, llvmpipe, softpipe, "Software" and
 *   Microsoft Basic Render count as software renderers.
 * - "software": act as if the renderer were a software one.
 * - "full": change nothing (viser's defaults).
 *
 * With a software renderer: every WebGL context of the page is created with `antialias: false` (no
 * MSAA drawing buffer), and, unless the URL fixes the canvas pixel ratio (`fixedDpr`, e.g. from
 * `toolaware studio --pixel-ratio`, which wins), `fixedDpr=0.5` is put in the URL before viser reads
 * it: a quarter of the pixels to shade. A small badge says so. What was decided is in
 * `window.__toolawareRender`.
 */
(() => {
  'use strict';
  const MODES = ['auto', 'full', 'software'];
  const SOFTWARE_PIXEL_RATIO = '0.5';
  const SOFTWARE_RE = /swiftshader|llvmpipe|softpipe|software|microsoft basic render/i;
  const DPR_KEY = 'toolaware.renderQuality.addedFixedDpr';  // sessionStorage: the fixedDpr we added
  const tag = document.currentScript;
  const url = new URL(window.location.href);
  const fromUrl = url.searchParams.get('renderQuality');
  const serverMode = (tag && tag.dataset.mode) || 'auto';
  const mode = MODES.includes(fromUrl) ? fromUrl : (MODES.includes(serverMode) ? serverMode : 'auto');
  const st = {
    mode,
    modeSource: MODES.includes(fromUrl) ? 'url' : 'server',
    software: false,
    renderer: null,
    antialias: null,    // false: forced off; null: what viser asks for
    pixelRatio: null,   // the fixed canvas pixel ratio in the URL, if any (null: viser's adaptive one)
    pixelRatioSource: null,  // 'render quality' (added here) or 'url'
    error: null,
  };
  window.__toolawareRender = st;

  const probeRenderer = () => {
    const c = document.createElement('canvas');
    const gl = c.getContext('webgl2') || c.getContext('webgl');
    if (!gl) return null;
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    const name = String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER) || '');
    const lose = gl.getExtension('WEBGL_lose_context');
    if (lose) lose.loseContext();
    return name;
  };
  const session = (op, value) => {
    try {
      if (op === 'get') return window.sessionStorage.getItem(DPR_KEY);
      if (op === 'set') window.sessionStorage.setItem(DPR_KEY, value);
      else window.sessionStorage.removeItem(DPR_KEY);
    } catch (e) { /* storage unavailable: a reload then keeps the URL as it is */ }
    return null;
  };

  try {
    if (mode !== 'full') {
      st.renderer = probeRenderer();
      st.software = mode === 'software' || (st.renderer !== null && SOFTWARE_RE.test(st.renderer));
    }
    // a fixedDpr this script added on an earlier load of this tab (a reload keeps the URL) is ours
    const added = session('get');
    const inUrl = url.searchParams.get('fixedDpr');
    const ours = inUrl !== null && added !== null && inUrl === added;
    if (st.software) {
      const getContext = HTMLCanvasElement.prototype.getContext;
      HTMLCanvasElement.prototype.getContext = function (type, attributes, ...rest) {
        if (type === 'webgl' || type === 'webgl2' || type === 'experimental-webgl') {
          attributes = Object.assign({}, attributes, {antialias: false});
        }
        return getContext.call(this, type, attributes, ...rest);
      };
      st.antialias = false;
      if (inUrl === null) {
        url.searchParams.set('fixedDpr', SOFTWARE_PIXEL_RATIO);
        window.history.replaceState(window.history.state, '', url.toString());
        session('set', SOFTWARE_PIXEL_RATIO);
        st.pixelRatio = parseFloat(SOFTWARE_PIXEL_RATIO);
        st.pixelRatioSource = 'render quality';
      } else {
        st.pixelRatio = parseFloat(inUrl);
        st.pixelRatioSource = ours ? 'render quality' : 'url';
      }
    } else if (ours) {  // added for a software renderer earlier; not wanted now
      url.searchParams.delete('fixedDpr');
      window.history.replaceState(window.history.state, '', url.toString());
      session('remove');
    } else if (inUrl !== null) {
      st.pixelRatio = parseFloat(inUrl);
      st.pixelRatioSource = 'url';
    }
  } catch (e) {
    st.error = String(e);
  }

  if (!st.software) return;
  const badge = () => {
    const known = st.renderer ? SOFTWARE_RE.exec(st.renderer) : null;
    const what = known ? `Software renderer (${known[0]})`
      : 'Software rendering settings (--render-quality software)';
    const dpr = st.pixelRatioSource === 'url' ? `pixel ratio ${st.pixelRatio} (from the URL)`
      : `pixel ratio ${st.pixelRatio}`;
    const off = st.modeSource === 'url' ? 'remove renderQuality from the URL'
      : '--render-quality full or ?renderQuality=full';
    const el = document.createElement('div');
    el.id = 'toolaware-render-badge';
    el.title = `WebGL renderer: ${st.renderer || 'unknown'}`;
    el.style.cssText = 'position:fixed;left:8px;bottom:8px;z-index:1000;max-width:60vw;'
      + 'padding:3px 6px 3px 8px;border-radius:4px;background:rgba(255,255,255,0.88);color:#333;'
      + 'font:12px/1.35 system-ui,sans-serif;box-shadow:0 1px 3px rgba(0,0,0,0.25);';
    const text = document.createElement('span');
    text.textContent = `${what}: antialiasing off, ${dpr}. To turn off: ${off}`;
    const close = document.createElement('button');
    close.type = 'button';
    close.textContent = '\u00d7';
    close.setAttribute('aria-label', 'hide');
    close.style.cssText = 'margin-left:6px;border:0;background:none;cursor:pointer;font-size:14px;'
      + 'line-height:1;color:#666;padding:0;';
    close.onclick = () => el.remove();
    el.append(text, close);
    document.body.appendChild(el);
  };
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', badge);
  else badge();
})();
