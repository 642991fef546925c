"""Town -> nuScenes map-expansion json (schema of map version 1.3) and the semantic-prior PNG."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .lane_graph import add_lane_connectors, lane_end_keys
from .town import CROSSING_WIDTH, DIRS, LANE_WIDTH, SIDEWALK_WIDTH, Town

MAP_VERSION = '1.3'
MASK_RESOLUTION = 0.1  # m per pixel, the devkit's MapMask default


class _MapBuilder:
    """Accumulates records of every map-expansion layer with fresh tokens."""

    LAYERS = ('polygon', 'line', 'node', 'drivable_area', 'road_segment', 'road_block', 'lane',
              'ped_crossing', 'walkway', 'stop_line', 'carpark_area', 'road_divider', 'lane_divider',
              'traffic_light', 'lane_connector')

    def __init__(self, tokens):
        self.tokens = tokens
        self.layers = {name: [] for name in self.LAYERS}
        self.arcline_path_3, self.connectivity = {}, {}
        self.lane_ends = {}  # see lane_graph.add_lane_connectors

    def node(self, x, y) -> str:
        tok = self.tokens()
        self.layers['node'].append({'token': tok, 'x': round(float(x), 4), 'y': round(float(y), 4)})
        return tok

    def polygon(self, corners) -> str:
        tok = self.tokens()
        nodes = [self.node(x, y) for x, y in corners]
        self.layers['polygon'].append({'token': tok, 'exterior_node_tokens': nodes, 'holes': []})
        return tok

    def line(self, points) -> str:
        tok = self.tokens()
        self.layers['line'].append({'token': tok, 'node_tokens': [self.node(x, y) for x, y in points]})
        return tok

    def add(self, layer, **fields) -> str:
        tok = self.tokens()
        self.layers[layer].append({'token': tok, **fields})
        return tok


def _rect(cx0, cx1, cy0, cy1):
    return [(cx0, cy0), (cx1, cy0), (cx1, cy1), (cx0, cy1)]


def _strip(p0, a, n, along0, along1, lat0, lat1):
    """Rectangle spanning [along0, along1] along unit a and [lat0, lat1] along unit normal n."""
    pts = [p0 + a * along0 + n * lat0, p0 + a * along1 + n * lat0,
           p0 + a * along1 + n * lat1, p0 + a * along0 + n * lat1]
    return [(float(p[0]), float(p[1])) for p in pts]


def build_map_json(town: Town, tokens) -> dict:
    """All layers of the map expansion for one town."""
    mb = _MapBuilder(tokens)
    segment_polys = []
    n_i, n_j = len(town.xs), len(town.ys)
    for i in range(n_i):
        for j in range(n_j):
            x, y, hv, hh = town.xs[i], town.ys[j], town.hw_v[i], town.hw_h[j]
            poly = mb.polygon(_rect(x - hv, x + hv, y - hh, y + hh))
            segment_polys.append(poly)
            mb.add('road_segment', polygon_token=poly, is_intersection=True, drivable_area_token='')
    for i in range(n_i):
        for j in range(n_j):
            for direction in (0, 1):  # each undirected edge once, from its west/south node
                i2, j2 = i + int(DIRS[direction][0]), j + int(DIRS[direction][1])
                if i2 >= n_i or j2 >= n_j:
                    continue
                segment_polys.append(_add_edge(mb, town, (i, j), direction))
    add_lane_connectors(mb, mb.lane_ends)
    mb.add('drivable_area', polygon_tokens=segment_polys)
    da_token = mb.layers['drivable_area'][0]['token']
    for rec in mb.layers['road_segment']:
        rec['drivable_area_token'] = da_token
    width, height = town.canvas_edge
    out = dict(mb.layers)
    out.update(arcline_path_3=mb.arcline_path_3, connectivity=mb.connectivity,
               canvas_edge=[width, height], version=MAP_VERSION)
    return out


def _add_edge(mb: _MapBuilder, town: Town, node, direction: int) -> str:
    """Road segment, blocks, lanes, dividers, sidewalks, crossings and stop lines of one edge."""
    i, j = node
    a = DIRS[direction]
    i2, j2 = i + int(a[0]), j + int(a[1])
    p0, p1 = town.node_xy(i, j), town.node_xy(i2, j2)
    hw, lanes, park = town.road_of_move(i, j, direction)
    h0, h1 = (town.hw_v[i], town.hw_v[i2]) if direction in (0, 2) else (town.hw_h[j], town.hw_h[j2])
    length = float(np.linalg.norm(p1 - p0))
    s0, s1 = h0, length - h1  # the edge between the two junction boxes
    left = np.array([-a[1], a[0]])
    seg_poly = mb.polygon(_strip(p0, a, left, s0, s1, -hw, hw))
    seg_tok = mb.add('road_segment', polygon_token=seg_poly, is_intersection=False, drivable_area_token='')
    mb.add('road_divider', line_token=mb.line([p0 + a * s0, p0 + a * s1]), road_segment_token=seg_tok)
    for travel in (direction, (direction + 2) % 4):  # both directions of the two-way road
        t_a = DIRS[travel]
        kerb = town.side_normal(travel)
        start = p0 if travel == direction else p1
        t0, t1 = (s0, s1) if travel == direction else (length - s1, length - s0)
        block = mb.polygon(_strip(start, t_a, kerb, t0, t1, 0.0, hw))
        block_tok = mb.add('road_block', polygon_token=block, road_segment_token=seg_tok,
                           from_edge_line_token='', to_edge_line_token='')
        for k in range(lanes):
            lat0, lat1 = k * LANE_WIDTH, (k + 1) * LANE_WIDTH
            lane_poly = mb.polygon(_strip(start, t_a, kerb, t0, t1, lat0, lat1))
            from_line = mb.line([start + t_a * t0 + kerb * lat0, start + t_a * t0 + kerb * lat1])
            to_line = mb.line([start + t_a * t1 + kerb * lat0, start + t_a * t1 + kerb * lat1])
            lane_tok = mb.add('lane', polygon_token=lane_poly, lane_type='CAR', from_edge_line_token=from_line,
                              to_edge_line_token=to_line, left_lane_divider_segments=[],
                              right_lane_divider_segments=[])
            centre = start + kerb * (lat0 + lat1) / 2
            heading = float(np.arctan2(t_a[1], t_a[0]))
            p_start, p_end = centre + t_a * t0, centre + t_a * t1
            mb.arcline_path_3[lane_tok] = [{
                'start_pose': [float(p_start[0]), float(p_start[1]), heading],
                'end_pose': [float(p_end[0]), float(p_end[1]), heading],
                'shape': 'LSL', 'radius': 999.0, 'segment_length': [0.0, float(t1 - t0), 0.0]}]
            mb.connectivity[lane_tok] = {'incoming': [], 'outgoing': []}
            n_from, n_to = ((i, j), (i2, j2)) if travel == direction else ((i2, j2), (i, j))
            k_out, k_in = lane_end_keys(n_from, n_to, travel, k)
            mb.lane_ends[k_out] = (lane_tok, p_start, heading, kerb)
            mb.lane_ends[k_in] = (lane_tok, p_end, heading, kerb)
        for k in range(1, lanes):  # dashed lane dividers between same-direction lanes
            line = mb.line([start + t_a * t0 + kerb * k * LANE_WIDTH, start + t_a * t1 + kerb * k * LANE_WIDTH])
            nodes = mb.layers['line'][-1]['node_tokens']
            mb.add('lane_divider', line_token=line,
                   lane_divider_segments=[{'node_token': n, 'segment_type': 'DOUBLE_DASHED_WHITE'} for n in nodes])
        mb.add('carpark_area', polygon_token=mb.polygon(_strip(start, t_a, kerb, t0, t1, lanes * LANE_WIDTH, hw)),
               orientation=float(np.arctan2(t_a[1], t_a[0])), road_block_token=block_tok)
        mb.add('walkway', polygon_token=mb.polygon(_strip(start, t_a, kerb, t0, t1, hw, hw + SIDEWALK_WIDTH)))
        # crossing at the far end, and the stop line of the incoming lanes just before it
        cross = mb.add('ped_crossing', polygon_token=mb.polygon(
            _strip(start, t_a, kerb, t1 - CROSSING_WIDTH, t1, -hw, hw)), road_segment_token=seg_tok)
        mb.add('stop_line', polygon_token=mb.polygon(
            _strip(start, t_a, kerb, t1 - CROSSING_WIDTH - 0.5, t1 - CROSSING_WIDTH, 0.0, lanes * LANE_WIDTH)),
            stop_line_type='PED_CROSSING', ped_crossing_tokens=[cross], traffic_light_tokens=[],
            road_block_token=block_tok)
    return seg_poly


def write_map(town: Town, root: Path, tokens) -> dict:
    """Write maps/expansion/<location>.json; returns the json dict."""
    data = build_map_json(town, tokens)
    path = Path(root) / 'maps' / 'expansion' / f'{town.location}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, separators=(',', ':')))
    return data


def write_prior_mask(town: Town, path: Path, resolution: float = MASK_RESOLUTION) -> None:
    """Drivable-area PNG as the devkit's MapMask reads it (row 0 = max y, 255 = drivable)."""
    width, height = town.canvas_edge
    rows, cols = int(np.ceil(height / resolution)), int(np.ceil(width / resolution))
    mask = np.zeros((rows, cols), np.uint8)
    for x, hv in zip(town.xs, town.hw_v):
        c0, c1 = int((x - hv) / resolution), int(np.ceil((x + hv) / resolution))
        r0 = int(rows - (town.ys[-1] + town.hw_h[-1]) / resolution)
        r1 = int(rows - (town.ys[0] - town.hw_h[0]) / resolution)
        mask[max(r0, 0):r1, c0:c1] = 255
    for y, hh in zip(town.ys, town.hw_h):
        r0, r1 = int(rows - (y + hh) / resolution), int(np.ceil(rows - (y - hh) / resolution))
        c0 = int((town.xs[0] - town.hw_v[0]) / resolution)
        c1 = int((town.xs[-1] + town.hw_v[-1]) / resolution)
        mask[max(r0, 0):r1, c0:c1] = 255
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), mask, [cv2.IMWRITE_PNG_COMPRESSION, 1])
