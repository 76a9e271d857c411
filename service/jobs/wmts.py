"""OGC WMTS 1.0.0 capabilities of a layer's pictures, for desktop GIS (QGIS, ArcGIS) and OpenLayers.

One capabilities document per layer: its picture products (``shaded``, ``svf``, ``ao``) as WMTS
layers ``{layer}-{product}`` of PNG tiles in RESTful form (``ResourceURL`` templates onto the tile
URLs every client uses), on the well-known ``WebMercatorQuad`` tile matrix set (EPSG:3857, OGC
scale set GoogleMapsCompatible; the layer's tile size), limited to the stored zooms and the data's
tiles. The query of the capabilities request (lighting, ``sky``, ``access_token``, …) is carried
into every template, as the TileJSON carries it; the ``DEM`` is a layer too (``{layer}-dem``,
Terrain-RGB PNG, for clients that decode heights).

The tile matrices follow OGC 17-083r2 (Two-Dimensional Tile Matrix Set, Annex D.1): at zoom ``z``
the pixel is ``2π·6378137 / (size·2^z)`` metres and the scale denominator that over 0.28 mm.
"""

from __future__ import annotations

from xml.etree import ElementTree as ET

from terrashade.service import facts
from terrashade.service.jobs.webmap import STYLE_PRODUCTS, Pairs, extent, query_string, tile_cover, token_pairs
from terrashade.tiles import grid
from terrashade.tiles.store import TileStore

NS = {"": "http://www.opengis.net/wmts/1.0", "ows": "http://www.opengis.net/ows/1.1",
      "xlink": "http://www.w3.org/1999/xlink", "gml": "http://www.opengis.net/gml"}
PIXEL_M = 0.00028
"""The standardized rendering pixel of OGC scale denominators, metres."""
WELL_KNOWN = "http://www.opengis.net/def/wkss/OGC/1.0/GoogleMapsCompatible"
CRS = "urn:ogc:def:crs:EPSG::3857"
TITLES = {"shaded": "sun and sky shading", "svf": "sky-view factor", "ao": "ambient occlusion",
          "dem": "DEM (Terrain-RGB: h = -10000 + (R*65536 + G*256 + B)*0.1 m)"}

for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(tag: str) -> str:
    """A qualified tag name: ``ows:Title`` or a WMTS one."""
    prefix, _, local = tag.rpartition(":")
    return f"{{{NS[prefix]}}}{local}"


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    e = ET.SubElement(parent, _q(tag), {(_q(k.replace("__", ":")) if "__" in k else k): v for k, v in attrs.items()})
    if text is not None:
        e.text = text
    return e


def scale_denominator(z: int, size: int) -> float:
    """The OGC scale denominator of zoom ``z`` of ``size``-pixel Web Mercator tiles."""
    return 2.0 * grid.ORIGIN_SHIFT / (size * (1 << z)) / PIXEL_M


def _matrix_set(parent: ET.Element, ident: str, size: int, maxzoom: int) -> None:
    tms = _sub(parent, "TileMatrixSet")
    _sub(tms, "ows:Identifier", ident)
    _sub(tms, "ows:SupportedCRS", CRS)
    if size == 256:
        _sub(tms, "WellKnownScaleSet", WELL_KNOWN)
    for z in range(maxzoom + 1):
        m = _sub(tms, "TileMatrix")
        _sub(m, "ows:Identifier", str(z))
        _sub(m, "ScaleDenominator", repr(scale_denominator(z, size)))
        _sub(m, "TopLeftCorner", f"{-grid.ORIGIN_SHIFT!r} {grid.ORIGIN_SHIFT!r}")
        _sub(m, "TileWidth", str(size))
        _sub(m, "TileHeight", str(size))
        _sub(m, "MatrixWidth", str(1 << z))
        _sub(m, "MatrixHeight", str(1 << z))


def _limits(parent: ET.Element, ident: str, bounds: tuple[float, float, float, float], minzoom: int,
            maxzoom: int, size: int) -> None:
    """The tiles of each stored zoom that the data's box touches."""
    link = _sub(parent, "TileMatrixSetLink")
    _sub(link, "TileMatrixSet", ident)
    lim = _sub(link, "TileMatrixSetLimits")
    for z in range(minzoom, maxzoom + 1):
        x0, y0, x1, y1 = tile_cover(z, bounds, size)
        m = _sub(lim, "TileMatrixLimits")
        _sub(m, "TileMatrix", str(z))
        for tag, v in (("MinTileRow", y0), ("MaxTileRow", y1), ("MinTileCol", x0), ("MaxTileCol", x1)):
            _sub(m, tag, str(v))


def capabilities(store: TileStore, name: str, base: str, pairs: Pairs) -> bytes:
    """The WMTS 1.0.0 capabilities XML of a layer; the templates carry the query ``pairs`` (but the
    ``product``, ``format`` and ``encoding`` each layer sets itself)."""
    pairs = [(k, v) for k, v in pairs if k.lower() not in ("product", "format", "encoding", "service", "request",
                                                          "version")]
    ext, size = extent(store, name), store.layer(name).tile_size
    ident = f"{facts.TMS_ID}-{size}" if size != 256 else facts.TMS_ID
    root = ET.Element(_q("Capabilities"), {"version": "1.0.0"})
    sid = _sub(root, "ows:ServiceIdentification")
    _sub(sid, "ows:Title", f"terrashade: {name}")
    _sub(sid, "ows:Abstract", "Terrain shading by spherical-harmonics exponentiation: pictures and DEM tiles.")
    _sub(sid, "ows:ServiceType", "OGC WMTS")
    _sub(sid, "ows:ServiceTypeVersion", "1.0.0")
    contents = _sub(root, "Contents")
    w, s, e, n = ext.bounds
    for product in (*STYLE_PRODUCTS, "dem"):
        lay = _sub(contents, "Layer")
        _sub(lay, "ows:Title", f"{name}: {TITLES[product]}")
        box = _sub(lay, "ows:WGS84BoundingBox", crs="urn:ogc:def:crs:OGC:2:84")
        _sub(box, "ows:LowerCorner", f"{w!r} {s!r}")
        _sub(box, "ows:UpperCorner", f"{e!r} {n!r}")
        _sub(lay, "ows:Identifier", f"{name}-{product}")
        style = _sub(lay, "Style", isDefault="true")
        _sub(style, "ows:Identifier", "default")
        _sub(lay, "Format", "image/png")
        _limits(lay, ident, ext.bounds, ext.minzoom, ext.maxzoom, size)
        if product == "dem":
            path = f"{base}/layers/{name}/dem/{{TileMatrix}}/{{TileCol}}/{{TileRow}}"
            qs = query_string([("encoding", "mapbox"), *token_pairs(pairs)])
        else:
            path = f"{base}/layers/{name}/tiles/{facts.TMS_ID}/{{TileMatrix}}/{{TileCol}}/{{TileRow}}.png"
            qs = query_string([("product", product), *pairs])
        _sub(lay, "ResourceURL", format="image/png", resourceType="tile", template=f"{path}?{qs}")
    _matrix_set(contents, ident, size, ext.maxzoom)
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
