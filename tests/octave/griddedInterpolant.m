classdef griddedInterpolant
  % Octave 7 stand-in for MATLAB's griddedInterpolant(V) on the default grid 1:size(V,d): interpn at the grid
  % vectors of a cell; 'nearest' extrapolation clamps the query to the grid.
  properties
    Values
    Method = 'linear'
    ExtrapolationMethod = 'linear'
  end
  methods
    function obj = griddedInterpolant(V)
      obj.Values = V;
    end
    function out = subsref(obj, s)
      if strcmp(s(1).type, '.')
        out = obj.(s(1).subs);
        return;
      end
      q = s(1).subs{1};
      V = obj.Values;
      n = ndims(V);
      for d = 1:numel(q)
        if strcmp(obj.ExtrapolationMethod, 'nearest')
          q{d} = min(max(q{d}, 1), size(V, d));
        end
      end
      grids = cell(1, numel(q));
      [grids{:}] = ndgrid(q{:});
      axes = arrayfun(@(d) 1:size(V, d), 1:numel(q), 'UniformOutput', false);
      out = interpn(axes{:}, double(V), grids{:}, obj.Method);
      out = cast(out, class(V));
    end
    function obj = subsasgn(obj, s, val)
      obj.(s(1).subs) = val;
    end
  end
end
